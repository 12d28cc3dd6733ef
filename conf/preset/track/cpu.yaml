# @package _global_
# Tracking numbers for a 2-core CPU: 100 particles (with the cpu encoder: 64² input, 10° codebook grid).
filter:
  num_particles: 100
  init_hypotheses: 100
  # The box check (rbpf.filter.FilterConfig.box_check_iou): where a detector box disagrees with the estimate's
  # projected box (IoU < 0.7; 0.5 until 2026-12-21) the estimate is lost and re-starts from the box. A small cpu
  # encoder can match a crop at a wrong scale above its calibrated threshold, so the filter may settle at a wrong
  # depth unflagged. Measured with and without it, and at 0.5 / 0.6 / 0.7: README, "Filter variants".
  # The paper has no such check: `filter.box_check_iou=null` turns it off.
  box_check_iou: 0.7
  # The depth check (rbpf.filter.FilterConfig.depth_check, rgbd only): in a frame with a detector box the estimate
  # is also lost when over half of the pixels its particles render lie in front of the measured depth by more than
  # depth_tau (the camera sees farther there: the object is not where they put it; an occluder only ever measures
  # nearer). A re-start at low visibility could sit 20 cm too near with every box check passed. Measured on the
  # seven per-object encoders' held-out-background sequences (well-tracked frames: at most 0.38; mean RGB-D AUC of
  # seeds 0-2 65.3 -> 74.5 banana, 72.4 -> 85.5 mustard bottle, none lower): README, "Filter variants". The paper
  # has no such check: `filter.depth_check=null` turns it off.
  depth_check: 0.5
  # The start-box agreement (rbpf.filter.FilterConfig.init_box_sigma): each (re-)initialisation hypothesis is also
  # scored by how well the box it projects to (its likely views' boxes) overlaps the start box, φ = exp(−(1 −
  # IoU)² / 2σ²). The small encoder's codebook score alone barely tells a crop at 0.7–0.85 of the true depth from
  # one at the truth, so RGB started 10–25 cm off and stayed there. Measured with and without it: README,
  # "Translation from a 2D box". The paper has no such factor: `filter.init_box_sigma=null` turns it off.
  init_box_sigma: 0.1
  # The box likelihood (rbpf.filter.FilterConfig.box_sigma): in every frame with a detector box, each particle's
  # weight is also × that same agreement φ under its rotation posterior, so the box the single frame reads its
  # translation from is a measurement of the filter too (mean RGB ADD(-S) AUC of the seven per-object encoders
  # 59.6 → 65.8). It also holds the filter at a wrong rotation and depth whose box fits, which the box check then
  # passes (the mustard bottle: 46.6 → 40.9). Measured with and without it, at σ 0.1 and 0.2, and with noisy
  # boxes: README, "Translation from a 2D box". The paper has no such term: `filter.box_sigma=null` turns it off.
  box_sigma: 0.1
  # The re-detection (rbpf.filter.FilterConfig.redetect_every / redetect_gain): every 5th frame with a detector box,
  # the box's initial hypotheses are scored again beside the estimate's translation (codebook Σ_R likelihood ×
  # start-box agreement, not the depth likelihood), and the estimate is lost when the best of them explains the
  # frame e^3 times better. A filter held at a wrong rotation and depth whose box fits passes the box check; this
  # sees it once the crop at the true pose scores clearly higher (the mustard bottle's RGB sequence 1: re-started
  # at frame 35 instead of never). Measured on the seven per-object encoders' RGB runs (sequence seeds 0-4: 3 of
  # 35 better, none worse; RGB-D, seeds 0-2: all 21 unchanged), and against checking every frame and gain 2.5:
  # README, "Filter variants". The paper has no such check: `filter.redetect_every=null` turns it off.
  redetect_every: 5
  redetect_gain: 3.0
