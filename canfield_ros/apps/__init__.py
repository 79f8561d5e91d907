"""Applications: the demo, scenarios, the canfield-kin CLI, the workspace study, figures
and the one-process bring-up. See docs/architecture.md."""
