# @package _global_
# Seconds-long run for tests and CI: tiny network, 64² input, 15° codebook grid.
preset_name: smoke
# Task numbers: preset/train/smoke.yaml (auto-encoder, codebook) and preset/track/smoke.yaml (filter).
