image: depot_like.pgm
mode: trinary
resolution: 0.04
origin: [-15.1, -7.74, 0.0]
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196
