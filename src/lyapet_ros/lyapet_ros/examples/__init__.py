"""Systems of one's own, written as a user would (numpy only, no lyapet import): see
docs/your_system.md."""
