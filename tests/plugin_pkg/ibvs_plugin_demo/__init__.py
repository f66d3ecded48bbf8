"""A plug-in package for aerial-ibvs: nothing here is imported until a goal or a parameter asks
for one of its entry points."""
