"""The hydra configs (train.yaml, eval.yaml and their groups), shipped as package data of
`tracepolicy.configs` so an installed library finds them (`tracepolicy.paths.config_dir`)."""
