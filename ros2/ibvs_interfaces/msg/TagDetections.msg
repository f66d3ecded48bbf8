# Every tag of one processed camera frame (schemas.messages.TagDetections); published for every
# frame, with an empty list when no tag is seen. header: the camera frame's stamp and optical frame.
std_msgs/Header header
TagDetection[] detections
float64 processing_time_ms  # wall time of the detection, ms
uint32 image_width          # pixels
uint32 image_height         # pixels
uint32 skipped_frames       # frames dropped (latest-only) so far
