"""The robot side: shapes, the phase clock, Method 1 and Method 2, and the agent node."""
