# Scanned textured drink bottle (pyrender example model, 1024² texture).
name: fuze
path: ../shared/assets/fuze/fuze.obj
scale: 1.0
missing_texture: error
uniform_color: [0.7, 0.7, 0.7]
symmetry: null
textured: null
recentre: true       # its origin lies ~51 % of the diameter from the box centre: rendered about it (poses converted)
