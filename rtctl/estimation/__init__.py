"""State estimation: from a plant's measurements to the state the controller uses (the
filters, the Kalman filter). Depends on rtctl.core and rtctl.rig.
"""
