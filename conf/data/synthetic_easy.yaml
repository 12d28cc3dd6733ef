# Easy synthetic sequence: slow, no occluders, little depth noise.
# Its values are datamodules.synthetic.PRESETS["easy"], the one copy of them (/schema/synthetic_easy, made by
# trainers.schemas from SequenceConfig.from_preset("easy")); override any field on top, e.g. data.n_frames=90.
defaults:
  - /schema/synthetic_easy@_here_
  - _self_
seed: ${seed}
