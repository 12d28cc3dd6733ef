# The embedded procedural demo object (rbpf.objects.default_object): textured, asymmetric, no file.
name: default
path: null
scale: 1.0
missing_texture: error
uniform_color: [0.7, 0.7, 0.7]
symmetry: null
textured: null
recentre: false      # mesh files only: the built-in object keeps its origin at its surface centroid
