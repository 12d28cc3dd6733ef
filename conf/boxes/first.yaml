# One video without annotations (trainers.track only): the user's box of the first frame starts the filter, which
# then tracks alone; after a failure it keeps predicting (there is no box to re-start from).
#   boxes=first boxes.first=[x0,y0,x1,y1]
defaults:
  - gt
  - _self_
source: first
first: null              # required: [x0, y0, x1, y1]
