# Domain-randomised AE training pairs (datamodules.render_ae.RenderAEDataModule): rendered object views
# composed per batch with background photos, occluder sprites and colour augmentation.
defaults:
  - /schema/augment@augment
  - _self_
batch_size: 64
pool_size: null           # rendered samples kept per worker; null → every sample rendered online (paper)
pool_refresh: null        # samples re-rendered per batch when pooled
num_workers: 1            # render workers per rank (each owns its GL context)
mp_context: spawn         # worker start method; fork hangs if the parent already holds a GL context
val_batches: 2            # fixed held-out batches (seed + val_seed_offset)
val_seed_offset: 100000
backgrounds:              # datamodules.backgrounds.BackgroundSource; null → black
  folder: null            # a folder of photos (PASCAL VOC, COCO, …); null → the photos bundled with installed packages
  limit: null             # at most this many photos of the folder, spread evenly over its sorted names
  cache: null             # where the folder's photos are decoded once (memory-mapped by every worker); null → ~/.cache/rbpf/backgrounds
  photos: train           # bundled photos: train (never the held-out ones) | all | none
  families: [noise, shapes, lines, gradient, stripes, checker]   # procedural families (never grain / cells: held out)
  procedural_prob: 0.0    # share of procedural backgrounds
  min_scale: 0.2
  colour_jitter: 0.3
# augment: datamodules.augment_config.AugmentConfig, every field and its default from the dataclass (/schema/augment,
# made from it by trainers.schemas); the presets set what differs (conf/preset/train/<preset>.yaml).
