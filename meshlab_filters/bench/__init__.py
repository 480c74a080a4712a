"""The benchmark engine (``meshmark bench``): models, the plan of tables, cells run in
worker processes, cached results, reports and figures. It lives on the MeshLab side
because its attacks (simplification, subdivision) and its MRMS come from pymeshlab."""
