# Detections in a CSV, one row per detection, pixel edges, gaps allowed:
#   scene_id,im_id,obj_id,x0,y0,x1,y1[,score]   (a dataset: rows of other scenes and objects are skipped)
#   im_id,x0,y0,x1,y1[,score]                   (one video, trainers.track only)
# Each frame's best-scoring detection at or above min_score is the box.   boxes=csv boxes.file=<csv>
defaults:
  - gt
  - _self_
source: csv
file: null               # required: the validator names it when missing
