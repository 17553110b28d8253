"""Controllers behind one Policy protocol: SAC, DDPG, LQR, classic planners, MPC."""
