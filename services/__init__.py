"""The deployable processes; each folder is one service with its own entry point."""
