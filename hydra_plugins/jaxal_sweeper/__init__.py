"""jaxal's Hydra sweeper (``hydra/sweeper=jaxal``, jaxal's default; ``jaxal_sweeper.JaxalSweeper``): Hydra's basic
sweeper, except that a failed job does not end the sweep. It lives in Hydra's ``hydra_plugins`` namespace because
Hydra instantiates sweepers from there only, and imports nothing of jaxal, so Hydra's scan of its plug-ins (in any
Hydra application of the environment) stays cheap."""
