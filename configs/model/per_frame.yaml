# Weather-robust camera input (over camera): each frame's colour channels standardised over its own pixels before
# the encoder, and the decoder reconstructs that standardised frame, so a sunset's colour and a haze's loss of
# contrast divide away instead of moving the latent of a model that learnt in clear weather
# (config.rs `ImageNorm::PerFrame`).
model: {image_norm: per_frame}
