"""Annexation: package a learned base network as a new option; task streams that grow the library."""
