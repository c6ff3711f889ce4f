"""Agents: the SAC actor and critics, and the naive straight-line agent."""
