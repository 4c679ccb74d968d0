"""morphostyle.model: the networks (``nets/``), their training (``train/``), evaluation (``eval/``) and inference
(``infer/``), configs and safetensors checkpoints; imports only ``motion`` (docs/architecture.md)."""
