"""The paper's 2-D toy domain: two point-moving skills, composed, constrained, drawn."""
