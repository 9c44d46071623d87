"""Agents: all share one pure interface (see ``aifdrive.agents.base.Agent``)."""
