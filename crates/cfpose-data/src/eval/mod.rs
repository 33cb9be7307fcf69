//! Evaluation of pose results against a dataset's ground truth (`cfpose eval`).
