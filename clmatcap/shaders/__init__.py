"""Shaders for real-time engines: ``clmatcap.glsl`` and a three.js ``ShaderMaterial`` using it."""
