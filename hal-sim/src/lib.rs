//! Simulated hardware: QPID DAQ, ESCON drives, EC-max motors, gearheads, lead screws, LM10 encoders. Built in the pipeline issue.
