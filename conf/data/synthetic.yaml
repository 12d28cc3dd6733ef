# Synthetic BOP-format tracking sequence (medium difficulty). Every key is a field of
# datamodules.synthetic.SequenceConfig with the dataclass's default (/schema/synthetic, made from it by
# trainers.schemas; hydra.utils.instantiate → SequenceConfig): this file sets only what differs. Render it with
# datamodules.synthetic.generate_sequence(out_dir, [object], config) and read it with datamodules.bop.BopSequence.
# Presets: data=synthetic_easy / data=synthetic_hard. Units: metres, m/s, degrees/s, pixels.
defaults:
  - /schema/synthetic@_here_
  - _self_
seed: ${seed}          # the run's seed: `-m seed=0,1,2` tracks three different sequences
