# The paper's RGB PoseRBPF (rbpf.filter.FilterConfig; every key maps 1:1, degrees and metres).
# The other variants take this file as their base (Hydra defaults `- rgb`) and override a few keys.
# Particle counts, init hypotheses and σ's per preset: conf/preset/track/<preset>.yaml.
variant: rgb
num_particles: 100
seed: ${seed}
device: ${device}
# motion priors (paper, "Motion Priors"): T_k ~ N(T_k-1 + α (T_k-1 − T_k-2), diag(σ_T²)); rotation blur σ_R
alpha: 0.5
translation_sigma: [0.01, 0.01, 0.02]   # metres per axis (x, y, z)
rotation_sigma_deg: 5.0
blur_truncate: 3.0                      # blur kernel half-width in σ
# observation likelihood (codebook matching)
similarity_sigma: 0.05                  # σ of φ around the max cosine similarity (paper: 0.03–0.1)
bf16_encoder: true
channels_last: true
fused_encoder: true                     # CPU: run the AutoEncoder through observation.FusedEncoder
match_dtype: float32                    # float32 | bfloat16
# resampling
resample_method: systematic             # systematic | stratified
resample_every_frame: true
ess_threshold: 0.5                      # · N, used when resample_every_frame is false
# estimate and failure detection
neighbourhood_deg: 30.0                 # Markley average over bins within this of the previous estimate
lost_threshold: null                    # max similarity below this → lost (re-initialised from the next box);
                                        # null → the object's threshold calibrated at training (codebook meta)
# initialisation from a 2D box
init_hypotheses: 100
init_depth: box                         # box: depths the box allows for any rotation (codebook view boxes; rgbd:
                                        # ∩ the measured depth in the box) | range: init_z_range
init_depth_margin: 0.05                 # widening of the box's depth range for box noise
init_z_range: [0.3, 1.5]                # metres, used when init_depth is range
init_centre_jitter: 0.05                # std, share of the box size
# RGB-D (used by rgbd)
depth_size: 64                          # rendered/observed depth RoI side, pixels
depth_margin: 0.02                      # metres
depth_tau: 0.05                         # metres
depth_sigma: 0.1
# PoseRBPF++ (used by plusplus)
plusplus_fraction: 0.5
plusplus_translation_sigma: [0.005, 0.005, 0.01]
# box-derived translations (gt_box, single_frame, plusplus with source=single_frame)
box_fill: 0.8
sync_timings: true
