# A user's own footage, no ground truth (datamodules.video.VideoSequence): a video file or an image folder,
# intrinsics from a YAML / JSON file, optional depth folder. Boxes from the command line or a detections file:
#   python -m trainers.track data=video data.path=clip.mp4 data.intrinsics=camera.yaml \
#       boxes=first boxes.first=[x0,y0,x1,y1] output.save_overlay=true
#   ... boxes=csv boxes.file=detections.csv        (im_id,x0,y0,x1,y1[,score]; gaps allowed)
_target_: datamodules.video.VideoSequence
path: ???               # video file (.mp4, .avi, …) or folder of images
intrinsics: ???         # YAML / JSON: fx, fy, cx, cy (or K 3×3, or cam_K 9 numbers)
depth: null             # folder of depth images, one per frame (for filter=rgbd)
depth_scale: 0.001      # metres per depth unit
scene_id: 0
origin_offset: null     # set by trainers.track from a re-centred object (object.recentre): results in the mesh's frame
