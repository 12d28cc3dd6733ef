# An object of a BOP dataset (datamodules.bop.bop_object): mesh <bop_root>/<models>/obj_<obj_id:06d>.ply in
# millimetres (→ metres; texture from the PLY's TextureFile comment, else vertex colours), symmetries from
# models_info.json. Every object of a dataset in one multirun, each into its own models folder (keyed by name):
#   python -m trainers.train -m object=bop object.obj_id=1,2,3,4,5,6,7,8,9,10,11,12,13,14,15,16,17,18,19,20,21
# T-LESS: object.bop_root=$BOP_ROOT/tless object.models=models_cad (train) / models (evaluate) object.name=tless_obj_${object.obj_id}
_target_: datamodules.bop.bop_object
bop_root: ${oc.env:BOP_ROOT,datasets/bop}/ycbv
obj_id: 1
name: ycbv_obj_${.obj_id}   # keys paths.models: outputs/models/<name>/<preset>
models: models
missing_texture: uniform
uniform_color: [0.7, 0.7, 0.7]
recentre: false
textured: null
