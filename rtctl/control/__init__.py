"""Controllers: HIFTC (paper and tuned), BC (44), PDC (43).

All speak hub torque [N m]. Found by name through `rtctl.control.factories`.
"""
