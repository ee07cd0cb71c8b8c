"""Policies that take surface normals as a perception input (``--policy.type=visuo_normal``)."""
