"""Ground-truth physics: Stokes flow above a wall, magnetics, Brownian motion, camera.

Never imports the learned model, fitting, adaptation, control or planning."""
