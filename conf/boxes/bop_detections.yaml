# The BOP default detections (a JSON list of {scene_id, image_id, category_id, bbox: [x, y, w, h], score, time}):
# each frame's best-scoring detection of the object at or above min_score starts or re-starts the filter; a frame
# without one gives no re-initialisation.   boxes=bop_detections boxes.file=<json> [boxes.min_score=0.5]
defaults:
  - gt
  - _self_
source: bop_detections
file: null               # required: the validator names it when missing
