"""odoscope.rtl: the Amaranth gateware of the PIG's data-acquisition FPGA."""
