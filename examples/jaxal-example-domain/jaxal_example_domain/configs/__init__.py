"""The plug-in's Hydra configs: ``domain/corridor.yaml`` (found through ``SPEC.config_dir``)."""
