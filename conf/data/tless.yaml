# T-LESS in BOP format (https://bop.felk.cvut.cz/datasets/: tless_base.zip, tless_models.zip and the FULL test
# split tless_test_primesense_all.zip — test_primesense_bop19 holds only the scored subset, not a video).
# hydra.utils.instantiate → datamodules.bop.BopSequence. Grey Primesense images are read as RGB.
_target_: datamodules.bop.BopSequence
root: ${oc.env:BOP_ROOT,datasets/bop}/tless
split: test_primesense
scene_id: 1
obj_id: ${oc.select:object.obj_id,2}  # object=bop's obj_id, else 2
load_depth: true
load_masks: false
box: obj
origin_offset: null  # set by trainers.track from a recentred object (object.recentre=true)
