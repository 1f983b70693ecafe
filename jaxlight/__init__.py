"""jaxlight: OpenGL's fixed-function lighting model as a differentiable JAX kernel."""
