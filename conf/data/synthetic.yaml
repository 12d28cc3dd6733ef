# Synthetic BOP-format tracking sequence (medium difficulty). Maps 1:1 onto
# datamodules.synthetic.SequenceConfig (hydra.utils.instantiate → SequenceConfig); render it with
# datamodules.synthetic.generate_sequence(out_dir, [object], config) and read it with datamodules.bop.BopSequence.
# Presets: data=synthetic_easy / data=synthetic_hard. Units: metres, m/s, degrees/s, pixels.
_target_: datamodules.synthetic.SequenceConfig
n_frames: 60
width: 640
height: 480
fx: 572.4
fy: 573.6
cx: null            # null → image centre
cy: null
fps: 30.0
z_min: 0.3
z_max: 1.0
speed_min: 0.05
speed_max: 0.2
angular_speed_min_deg: 20.0
angular_speed_max_deg: 60.0
n_occluders: 2
full_occlusion: [[40, 8]]   # (start frame, length) spans where a panel hides the first object
occlusion_ramp: 4
depth_noise_std: 0.002
depth_dropout: 0.03
background_depth: 1.5
depth_scale: 0.1
camera_motion: false
camera_translation: 0.03
camera_rotation_deg: 3.0
n_lights: 2
backgrounds: heldout    # heldout: only backgrounds AE training never sees | photos: every bundled photo
seed: ${seed}          # the run's seed: `-m seed=0,1,2` tracks three different sequences
