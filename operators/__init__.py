"""OrthoFace operators, one module per capability (io, ...); ``blend_data`` is the one bpy <-> numpy adapter.

Each capability module has a ``classes`` tuple and ``register()`` / ``unregister()``; the add-on's
``__init__.py`` lists the modules to register, in order.
"""
