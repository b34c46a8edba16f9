"""Board support: the logger's pins on real boards, the board top, bitstream builds."""
