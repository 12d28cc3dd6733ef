# @package _global_
# The demo preset: a usable encoder of the default object in ~8–12 minutes on a 2-core CPU, 100 particles.
preset_name: cpu
# Task numbers: preset/train/cpu.yaml (auto-encoder, codebook) and preset/track/cpu.yaml (filter).
