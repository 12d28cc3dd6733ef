# YCB foam brick: texture_map.png is missing from the shared assets → uniform colour, textureless AE loss.
# 180° symmetric about z through the brick centre (mean surface mismatch after the turn ≈ 1.7 mm).
name: 061_foam_brick
path: ../shared/assets/ycb_models/061_foam_brick/textured_simple_reoriented.obj
scale: 1.0
missing_texture: uniform
uniform_color: [0.75, 0.25, 0.2]
symmetry:
  kind: discrete
  axis: [0.0, 0.0, 1.0]
  order: 2
  centre: [-0.0095, -0.0021, 0.0]
textured: null
recentre: true       # its origin lies 1.3 cm (12 % of the diameter) from the box centre: rendered about the box centre (poses converted)
