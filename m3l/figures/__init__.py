"""Figure code: plot functions that take tidy result frames and return matplotlib Figures."""
