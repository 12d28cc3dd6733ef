# YCB 009_gelatin_box: texture missing from the shared assets → uniform colour, textureless AE loss.
name: 009_gelatin_box
path: ../shared/assets/ycb_models/009_gelatin_box/textured_simple_reoriented.obj
scale: 1.0
missing_texture: uniform
uniform_color: [0.85, 0.2, 0.25]
symmetry: null
textured: null
recentre: true       # its origin lies 3.1 cm (27 % of the diameter) from the box centre: rendered about the box centre (poses converted)
