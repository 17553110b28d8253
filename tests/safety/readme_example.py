import numpy as np

from hybridorbit.safety import CBFSafetyFilter, Obstacles, SafetyConfig, SafetyCounters

flt = CBFSafetyFilter(SafetyConfig(dt_s=30.0))  # 20 N per RTN axis; 1 km / 200 m distances
r = np.array([6878e3, 0.0, 0.0])  # spacecraft ECI position [m]
v = np.array([0.0, 7612.6, 0.0])  # spacecraft ECI velocity [m/s]
obstacles = Obstacles(
    rel_position=[[0.0, 600.0, 0.0], [900.0, -3.0e6, 0.0]],  # object minus spacecraft [m]
    rel_velocity=[[0.0, -1.0, 0.0], [0.0, 1000.0, 0.0]],  # proximity (1 m/s), crossing
    radius=[5.0, 5.0],  # hard-body radii [m], added to d_safe
)
counters = SafetyCounters()
u_nominal = np.array([0.0, 1.0, 0.0])  # controller: full thrust along T, at the object
u_safe, record = flt.filter(u_nominal, r, v, 500.0, obstacles)  # normalised RTN in, out
counters.update(record)
print("safe command (RTN, x 20 N):", np.round(u_safe, 4))
print("active:", record.active, record.active_constraints, record.status)
print(f"deviation {record.deviation_n:.2f} N, call {record.solve_time_s * 1e6:.0f} us")
print(counters.as_dict())
