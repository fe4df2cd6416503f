"""Motion planning: trajectory timing, the optimizer, BIT*, and the expert that combines them."""
