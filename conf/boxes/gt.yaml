# Where (re-)initialisation boxes come from: boxes=<gt|bop_detections|csv|first> (trainers.track and
# trainers.evaluate). The filter never sees a pose from them; the ground truth is read for scoring only.
# gt: the detector stand-in, the dataset's annotated 2D box of the object, optionally jittered. A frame whose
# visible fraction is below min_visib_fract (e.g. fully occluded), or whose box is under 4 px, has no box, like a
# detector miss. This file holds every key of the group; the other options take it as their base.
source: gt
kind: obj                 # obj: the whole silhouette, as an amodal detector gives (its size is the depth prior of
                          # re-initialisation, so a half-hidden object does not look twice as far)
                          # | visib: box of the visible mask (BOP readers; YCB-Video's -box.txt is its one box)
min_visib_fract: 0.1
centre_noise: 0.0         # std of the box-centre shift per axis, share of the box side
scale_noise: 0.0          # std of the relative change of the box size
seed: ${seed}
file: null                # bop_detections / csv: the detections file
min_score: null           # bop_detections / csv: detections scoring below this are ignored (null: none)
first: null               # first: [x0, y0, x1, y1] pixels
