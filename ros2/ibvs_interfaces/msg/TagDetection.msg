# One detected AprilTag (schemas.messages.TagDetection).
int32 id                  # AprilTag id
string family             # '16h5', '25h9', '36h10' or '36h11'
Point2[4] corners         # TL, TR, BR, BL of the printed tag's own image, pixels
Point2 center             # homography image of the tag centre, pixels
float64 decision_margin   # detector confidence, larger is better
int32 hamming             # corrected bit errors
