"""The learned A2DO odometry frontend: everything that needs torch.

Range-image projection, the network, its losses, training and the streaming odometry source live
here. This package never imports gtsam or kiss_icp (a test keeps it so).
"""
