"""The boat and its world as the simulator knows them: 3-DOF vessel, disturbances, battery."""
