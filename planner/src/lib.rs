//! Task trajectories (board writing, lines, arcs, waypoint files) and their time scaling. Built in the pipeline issue.
