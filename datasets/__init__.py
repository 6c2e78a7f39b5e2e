"""Affordance library, episode buffers, MCAP writer/reader, exporters."""
