"""odoscope.sim: the paper's models, the pipeline and PIG run simulator, the golden model
of the gateware, and (later) bus models for cocotb."""

from .elbow import elbow_displacements as elbow_displacements
