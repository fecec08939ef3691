# The heading-up bird's-eye camera framed to see a leader: 1 px/m along the heading, the ego 85% down the frame,
# so 54 m ahead and 10 m behind show (the square 2 px/m view shows 21 m ahead, short of the 1.5 s gap the expert
# keeps), at the 2 px/m lateral scale that puts a 0.5 m lane offset at one pixel.
birdseye: true
birdseye_forward_ppm: 1.0
birdseye_ego_row: 0.85
