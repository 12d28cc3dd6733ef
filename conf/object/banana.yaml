# YCB banana (scanned, 4096² texture present). Textured, asymmetric.
name: 011_banana
path: ../shared/assets/ycb_models/011_banana/textured_simple_reoriented.obj
scale: 1.0
missing_texture: error
uniform_color: [0.7, 0.7, 0.7]
symmetry: null
textured: null
recentre: true       # its origin lies 3.0 cm (15 % of the diameter) from the box centre: rendered about the box centre (poses converted)
