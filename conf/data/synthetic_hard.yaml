# Hard synthetic sequence: fast, four occluders, a 15-frame full occlusion, noisy depth, moving camera.
# Its values are datamodules.synthetic.PRESETS["hard"], the one copy of them (/schema/synthetic_hard, made by
# trainers.schemas from SequenceConfig.from_preset("hard")); override any field on top, e.g. data.n_frames=90.
defaults:
  - /schema/synthetic_hard@_here_
  - _self_
seed: ${seed}
