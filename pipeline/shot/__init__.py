"""Reading a USD shot once into plain data: the shot, its camera, lights, render settings, products and frame specs.
May import rig and shading (whose material_reading reads the shot's materials); nothing else from pipeline."""
