"""Orchestrator: scenarios, design, virtual clock, launching, recording, log tools and CLI."""
