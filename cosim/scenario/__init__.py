"""The scenario: TOML resolved into typed sections by one schema, and checked before anything runs."""
