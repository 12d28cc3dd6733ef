# YCB 035_power_drill: texture missing from the shared assets → uniform colour, textureless AE loss.
name: 035_power_drill
path: ../shared/assets/ycb_models/035_power_drill/textured_simple_reoriented.obj
scale: 1.0
missing_texture: uniform
uniform_color: [0.2, 0.35, 0.75]
symmetry: null
textured: null
recentre: true       # its origin lies 9.3 cm from the box centre: rendered about the box centre (poses converted)
