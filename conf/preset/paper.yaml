# @package _global_
# The paper's setting: 128² input, batch 64, 150k iterations, Adam 2e-4, 5° codebook grid (191,808 views).
preset_name: paper
# Task numbers: preset/train/paper.yaml (auto-encoder, codebook) and preset/track/paper.yaml (filter).
