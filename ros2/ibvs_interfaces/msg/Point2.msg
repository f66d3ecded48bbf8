# A pixel position, OpenCV pixel-centre convention (the centre of the top-left pixel is (0, 0)).
float64 u  # column (x), pixels
float64 v  # row (y), pixels
