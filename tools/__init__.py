"""System tools around the services: the launcher CLI, router, recorder, replay, status."""
