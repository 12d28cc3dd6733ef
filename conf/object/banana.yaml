# YCB banana (scanned, 4096² texture present). Textured, asymmetric.
name: 011_banana
path: ../shared/assets/ycb_models/011_banana/textured_simple_reoriented.obj
scale: 1.0
missing_texture: error
uniform_color: [0.7, 0.7, 0.7]
symmetry: null
textured: null
recentre: false      # true: move the mesh origin to its bounding-box centre (poses converted)
