"""aerial-ibvs services: sim, detector, controller, task_cli, and the shared bus layer."""
