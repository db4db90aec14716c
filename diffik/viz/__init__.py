"""Stage 5: figures and video of the seed's results and of loop runs.

They need the ``viz`` extra (matplotlib, imageio, imageio-ffmpeg), imported when a figure
or a video is made: the modules import without it, and a missing one is a
:class:`~diffik.MissingExtra`.
"""
