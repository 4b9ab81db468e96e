//! V&V harness: condition, replication and range modes, operator expectations,
//! correctness/coverage/fidelity/reliability metrics. (Not built yet.)
