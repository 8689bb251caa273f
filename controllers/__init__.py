"""Consensus controllers (graphs, first-order operators, protocols); being written."""
