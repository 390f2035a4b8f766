"""Running jobs: the controller loop (`controller`) and the backends that run a game's pods."""
