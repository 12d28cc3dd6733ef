# Hard synthetic sequence: fast, four occluders, a 15-frame full occlusion, noisy depth, moving camera
# (= PRESETS["hard"] in datamodules/synthetic.py).
defaults:
  - synthetic
  - _self_
speed_min: 0.1
speed_max: 0.3
angular_speed_min_deg: 45.0
angular_speed_max_deg: 90.0
n_occluders: 4
full_occlusion: [[30, 15]]
depth_noise_std: 0.004
depth_dropout: 0.08
camera_motion: true
