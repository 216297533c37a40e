"""Reading and writing: MatCap images, the sphere's disk, meshes and normal maps."""
