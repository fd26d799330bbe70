//! Camera localiser: tag detection, floor homography, simulated camera. Not written yet: see README.md.
