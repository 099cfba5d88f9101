"""File exchange: reading scans (:mod:`.io`), checking them at the boundary (:mod:`.validation`), writing meshes
and OpenSCAD (:mod:`.export`) and STEP (:mod:`.step`)."""
