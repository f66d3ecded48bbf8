# One visual feature of a Servo feedback (schemas.messages.Feedback.feature_rows).
string name     # e.g. 'xn', 'yn', 'an', 'theta' (moments) or 'x0', 'y0', ... (points)
string unit     # 'm', 'rad', '1' (dimensionless)
float64 s       # current value
float64 s_star  # desired value
float64 error   # s - s_star (thesis F3)
