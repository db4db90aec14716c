"""Stage 5: figures and video of the seed's results and of loop runs (matplotlib, imageio)."""
