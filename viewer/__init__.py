"""morphostyle.viewer: the moderngl skeleton viewer (imports only motion and protocol;
docs/architecture.md).

``scene`` (Actor, Overlay, ViewFrame: what is drawn), ``camera`` (orbit camera and its matrices),
``renderer`` (one renderer for a glfw window and a headless EGL framebuffer), ``font`` (the overlay's
bitmap font atlas), ``shaders`` (GLSL), ``source`` (frame sources: clips, the procedural performer,
files, and the opener registry recorded sessions plug into), ``procedural`` (the procedural
performer), ``window`` (glfw window and draw loop), ``cli`` (``morphostyle render``), ``bench``.
"""
