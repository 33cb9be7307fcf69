//! Our own weight files: safetensors with the model config beside them.
