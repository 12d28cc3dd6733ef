# YCB-Video in BOP format (https://bop.felk.cvut.cz/datasets/: ycbv_base.zip, ycbv_models.zip and the FULL test
# split ycbv_test_all.zip — test_bop19 holds only the scored keyframes, which is not a video to track).
# hydra.utils.instantiate → datamodules.bop.BopSequence. Meshes: <root>/models/obj_<id:06d>.ply in mm.
_target_: datamodules.bop.BopSequence
root: ${oc.env:BOP_ROOT,datasets/bop}/ycbv
split: test
scene_id: 48
obj_id: ${oc.select:object.obj_id,1}  # object=bop's obj_id, else 1 (002_master_chef_can)
load_depth: true
load_masks: false
box: obj            # obj: full silhouette box; visib: visible-part box
origin_offset: null  # set by trainers.track from a recentred object (object.recentre=true)
