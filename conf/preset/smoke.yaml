# @package _global_
# A run of about a minute for tests and CI (seconds of fitting; most of it renders the 15° codebook, which the tests
# coarsen with codebook.grid_step_deg=30): tiny network, 64² input.
preset_name: smoke
# Task numbers: preset/train/smoke.yaml (auto-encoder, codebook) and preset/track/smoke.yaml (filter).
