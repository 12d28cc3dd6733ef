# The paper's RGB PoseRBPF. Every key is a field of rbpf.filter.FilterConfig, with the dataclass's default
# (/schema/filter, made from it by trainers.schemas): this file sets only what differs. Units: degrees and
# metres; the fields and what they mean: FilterConfig's docstring, or `python -m trainers.track --cfg job`.
# The other variants take this file as their base (Hydra defaults `- rgb`) and override a few keys.
# Particle counts, init hypotheses and σ's per preset: conf/preset/track/<preset>.yaml.
defaults:
  - /schema/filter@_here_
  - _self_
variant: rgb
seed: ${seed}
device: ${device}
