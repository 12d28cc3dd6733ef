# Augmented Auto-Encoder (rbpf.autoencoder.AutoEncoder): 4 conv 5x5 stride 2 + ReLU, linear code; mirrored decoder.
input_size: 128
channels: [128, 256, 256, 512]
code_dim: 128
norm: null              # null (the paper's network) | batch (BatchNorm after each conv: escapes the mean-image plateau in far fewer steps)
antialias: false        # true: a fixed binomial low-pass before every strided encoder conv (codes move less under a crop shift)
channels_last: true
