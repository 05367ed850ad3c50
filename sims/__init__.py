"""sims: typed scenarios, closed-loop diagrams and their runs, benches, and the `uvms`
command. Nothing imports sims. See docs/architecture.md."""
