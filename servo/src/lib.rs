//! The 3N-channel PID cable servo of eq. (8) and its safety supervision. Built in the pipeline issue.
