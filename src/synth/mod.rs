//! Synthetic recordings with ground truth from a virtual Kinect (DESIGN §8).
