"""Self-propelled agents that learn to migrate through unsteady flows with minimal energy."""

__version__ = "0.1.0"
