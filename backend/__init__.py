"""The estimation backend: everything that needs gtsam or kiss-icp.

IMU preintegration, the iSAM2 smoother, noise models, the KISS-ICP adapter, the cross-check, loop
closure and the map live here. This package never imports torch (a test keeps it so).
"""
