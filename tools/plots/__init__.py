"""Plots the CLI writes (matplotlib, headless)."""
