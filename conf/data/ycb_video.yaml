# YCB-Video in its original PoseCNN layout (https://rse-lab.cs.washington.edu/projects/posecnn/).
# hydra.utils.instantiate → datamodules.ycbv.YcbvSequence. obj_id = 1-based index into classes.txt.
_target_: datamodules.ycbv.YcbvSequence
root: ${oc.env:YCB_VIDEO_ROOT,datasets/YCB_Video_Dataset}
seq: "0048"
classes_file: null  # null → <root>/classes.txt or <root>/image_sets/classes.txt
obj_id: ${oc.select:object.obj_id,1}  # object=bop's obj_id, else 1
load_depth: true
load_masks: true
origin_offset: null  # set by trainers.track from a recentred object (object.recentre=true)
