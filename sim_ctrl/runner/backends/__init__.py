"""Backends run the Kubernetes objects of one game: local processes, Docker, Kubernetes."""
