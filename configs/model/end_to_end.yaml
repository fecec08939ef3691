# Behaviour cloning shapes the world model too (loss.cloning): the expert's labels train the encoder and the RSSM
# beside the reconstruction, so the features keep what the decision needs (a leader's gap and closing speed a few
# pixels show) and not only what redraws the frame. DreamerV3's actor never reaches the world model; camera
# students of privileged experts (MILE, Roach's student) train end to end. Combine: --configs cpu,camera,end_to_end.
loss: {cloning: 1.0}
