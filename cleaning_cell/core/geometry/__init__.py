"""Part geometry (§III): meshes, test surfaces, transforms, stains, part loading."""
