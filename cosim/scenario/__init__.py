"""The scenario: TOML files resolved into typed sections by one schema, checked (ranges, a probe of the first steps, the memory budget) before anything runs."""
