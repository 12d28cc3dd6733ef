# YCB 006_mustard_bottle: texture missing from the shared assets → uniform colour, textureless AE loss.
name: 006_mustard_bottle
path: ../shared/assets/ycb_models/006_mustard_bottle/textured_simple_reoriented.obj
scale: 1.0
missing_texture: uniform
uniform_color: [0.95, 0.8, 0.1]
symmetry:            # untextured: 180° about its long axis through its centre (mean surface mismatch 2.4 mm)
  kind: discrete
  axis: [0.001, 0.0, 1.0]
  order: 2
  centre: [0.0053, -0.0076, 0.0118]
textured: null
recentre: true       # its origin lies 1.5 cm (8 % of the diameter) from the box centre: rendered about the box centre (poses converted)
