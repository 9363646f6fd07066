"""Test doubles: fake device bindings, PTY harness helpers, synthetic inputs."""
