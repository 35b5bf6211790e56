//! System tests that start real cdhrm processes live in `tests/`; see the pipeline issue.
