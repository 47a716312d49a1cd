"""The safety supervisor: limits, trips and the safe stop of every run. Depends on
rtctl.core and rtctl.rig.
"""
