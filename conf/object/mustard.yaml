# YCB 006_mustard_bottle: texture missing from the shared assets → uniform colour, textureless AE loss.
name: 006_mustard_bottle
path: ../shared/assets/ycb_models/006_mustard_bottle/textured_simple_reoriented.obj
scale: 1.0
missing_texture: uniform
uniform_color: [0.95, 0.8, 0.1]
symmetry: null
textured: null
recentre: true       # its origin lies 1.5 cm (8 % of the diameter) from the box centre: rendered about the box centre (poses converted)
