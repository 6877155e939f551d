# The cruise-capped setup (before the paper's dynamics became the default): a 1 m/s speed cap and the
# straight-ray braking envelope. Use it on top of an environment:
#   ./hnav eval --env two_room --policy dirichlet --headless --params-file config/cruise/cruise.yaml
# (the same with `hnav run` and `hnav experiment`). Other caps: -p mixing_policy:v_max:=2.0.
mixing_policy:
  ros__parameters:
    v_max: 1.0            # m/s cruise cap
    governor: directional # braking distance along the straight ray u
    kp: 3.0               # PD gain of the cruise setup
    feedforward: 0.0      # the plain PD law, as this setup was measured
    lat_fraction: 0.6     # unused by its directional envelope; kept as it was
    turn_brake_tries: 1   # the safety filter's turn_brake as this setup was measured
