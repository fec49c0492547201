"""Where the boats are: water and its paths, docks and their queues, density functions."""
