# YCB foam brick: texture_map.png is missing from the shared assets → uniform colour, textureless AE loss.
# Untextured, it is a square prism (5.1 × 5.2 × 7.8 cm): 90° turns about its long axis and 180° turns about the
# four axes across it, through its centre (its oriented bounding box, in the mesh file's frame; mean surface
# mismatch after each turn 1.7–2.3 mm), so lookup and ADD-S count those 8 poses as one.
name: 061_foam_brick
path: ../shared/assets/ycb_models/061_foam_brick/textured_simple_reoriented.obj
scale: 1.0
missing_texture: uniform
uniform_color: [0.75, 0.25, 0.2]
symmetry:
  kind: discrete
  axis: [[-0.337, -0.941, -0.018], [-0.037, 0.032, -0.999], [0.941, -0.336, -0.045], [0.639, -0.215, -0.738],
         [-0.691, 0.26, -0.674]]
  order: [4, 2, 2, 2, 2]
  centre: [-0.0096, -0.0025, 0.0083]
textured: null
recentre: true       # its origin lies 1.3 cm (12 % of the diameter) from the box centre: rendered about the box centre (poses converted)
