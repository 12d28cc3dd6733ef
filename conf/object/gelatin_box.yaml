# YCB 009_gelatin_box: texture missing from the shared assets → uniform colour, textureless AE loss.
# Untextured, it is a box with three different sides: 180° symmetric about each of its three axes through
# its centre (its oriented bounding box, in the mesh file's frame; mean surface mismatch after each turn
# 1.7–2.0 mm), so lookup and ADD-S count those turns as right — a textured gelatin box would not be symmetric.
name: 009_gelatin_box
path: ../shared/assets/ycb_models/009_gelatin_box/textured_simple_reoriented.obj
scale: 1.0
missing_texture: uniform
uniform_color: [0.85, 0.2, 0.25]
symmetry:
  kind: discrete
  axis: [[0.666, -0.746, -0.001], [0.746, 0.666, 0.007], [-0.005, -0.006, 1.0]]
  order: 2
  centre: [-0.0001, 0.002, 0.0306]
textured: null
recentre: true       # its origin lies 3.1 cm (27 % of the diameter) from the box centre: rendered about the box centre (poses converted)
