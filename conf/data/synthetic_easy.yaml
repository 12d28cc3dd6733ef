# Easy synthetic sequence: slow, no occluders, little depth noise (= PRESETS["easy"] in datamodules/synthetic.py).
defaults:
  - synthetic
  - _self_
speed_max: 0.1
angular_speed_max_deg: 40.0
n_occluders: 0
full_occlusion: []
depth_noise_std: 0.001
depth_dropout: 0.01
