# Domain-randomised AE training pairs (datamodules.render_ae.RenderAEDataModule): rendered object views
# composed per batch with background photos, occluder sprites and colour augmentation.
batch_size: 64
pool_size: null           # rendered samples kept per worker; null → every sample rendered online (paper)
pool_refresh: null        # samples re-rendered per batch when pooled
num_workers: 1            # render workers per rank (each owns its GL context)
mp_context: spawn         # worker start method; fork hangs if the parent already holds a GL context
val_batches: 2            # fixed held-out batches (seed + val_seed_offset)
val_seed_offset: 100000
backgrounds:              # datamodules.backgrounds.BackgroundSource; null → black
  folder: null            # a folder of photos (PASCAL VOC, COCO, …); null → the photos bundled with installed packages
  limit: null
  photos: train           # bundled photos: train (never the held-out ones) | all | none
  families: [noise, shapes, lines, gradient, stripes, checker]   # procedural families (never grain / cells: held out)
  procedural_prob: 0.0    # share of procedural backgrounds
  min_scale: 0.2
  colour_jitter: 0.3
augment:                  # datamodules.render_ae.AugmentConfig
  shift_px: 5.0           # at 128², scaled with size
  reshift: false          # redraw each sample's shift whenever it is composed (pooled views move every batch)
  scale_range: [0.975, 1.025]
  n_distractors: 3
  n_clutter: 0               # up to this many sprites behind the object (other objects in the background) …
  clutter_prob: 0.5          # … in this share of the samples
  retexture_prob: 0.0        # share of sprites re-coloured with a procedural pattern
  distractor_pool: 24
  distractor_depth: [0.7, 0.95]
  distractor_spread: 1.5     # occluder centres within ±1.5 half-images: ~20% of samples unoccluded
  sprite_pool: null          # rendered occluder sprites kept per worker; null → fresh for every occluder
  sprite_refresh: 8          # sprites re-rendered per batch when pooled
  n_lights: 2
  ambient_range: [0.1, 0.5]
  background_prob: 1.0
  brightness: 0.3
  contrast: 0.3
  saturation: 0.3
  hue: 0.05
  jitter_prob: 0.8
  noise_std: 0.03
  noise_prob: 0.5
  blur_prob: 0.3
  blur_sigma: [0.1, 1.2]
