"""The names the simulator's commands offer: the [plant] keys a fit may free, the rig effects
by the names `rtctl identify --fit-effects` takes, the export formats. Apart from the modules
that compute with them (rig_model, output_error, export) so that `rtctl`, which builds every
command's parser on each start, does not load scipy or the simulator's kernels to list them."""

# Parameters inside the ZOH matrix (changing one means a new expm).
DYNAMIC_KEYS = ("EI", "c", "I", "hub_friction_nm_s", "motor_k_t", "motor_R_m", "T", "tip_mass_kg")
# Rig effects the fit may use (docs/simulator.md "Rig effects"): the tip mass is linear (a
# DYNAMIC_KEY); Coulomb friction acts on the trajectory, the gauge's position and low-pass
# on what the gauge reads of it.
EFFECT_KEYS = ("tip_mass_kg", "coulomb_friction_nm", "gauge_position_m", "gauge_lowpass_hz", "backlash_rad")
# The effects by the names `rtctl identify --fit-effects` takes, and the keys each frees.
EFFECTS = {"coulomb": ("coulomb_friction_nm",), "tip_mass": ("tip_mass_kg",),
           "gauge": ("gauge_position_m", "gauge_lowpass_hz"), "backlash": ("backlash_rad",)}
GAUGE_KEYS = ("gauge_position_m", "gauge_lowpass_hz")     # the output only: no new trajectory
# Keys whose change needs a new simulation (the rest are linear in the outputs).
SIMULATED_KEYS = DYNAMIC_KEYS + ("coulomb_friction_nm", "backlash_rad") + GAUGE_KEYS
# Parameters of the strain-gauge model strain_v = gain z''(y_g) + offset.
SENSOR_KEYS = ("strain_gain_v_per_curvature", "strain_offset_v")
FIT_KEYS = DYNAMIC_KEYS + ("coulomb_friction_nm", "backlash_rad") + GAUGE_KEYS + SENSOR_KEYS
HELD_KEYS = ("rho", "L", "segments")      # measured with a scale and a ruler: never fitted
MOTOR_KEYS = ("motor_k_t", "motor_R_m")
# The strain-gauge model's two keys, by role (output_error fits them linearly).
GAIN_KEY, OFFSET_KEY = SENSOR_KEYS
# `rtctl model export --format`
FORMATS = ("npz", "mat", "python-control")
