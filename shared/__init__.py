"""LFG-Nav's common library: message contracts, key expressions, bus helpers, configuration."""
