"""The paper's laws: guidance, energy barriers and the safety filter, modes, yaw, TDs, ESOs, kinetics."""
