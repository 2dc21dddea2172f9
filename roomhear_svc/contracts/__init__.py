"""Contracts between the planner and the drivers: messages, Protocols, key expressions."""
