"""gravsnake control: the robot description, model, laws, Lyapunov tools and the nodes."""
