# @package _global_
# A usable encoder for the default object in ~15 minutes on a 2-core CPU.
preset_name: cpu
# Task numbers: preset/train/cpu.yaml (auto-encoder, codebook) and preset/track/cpu.yaml (filter).
