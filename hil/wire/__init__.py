"""What both ends of the wire share: end-to-end protection (e2e), the frame codec (codec), the
values and syntax the ends agree on besides the layout (protocol), frame logs and session records
(log), and the bus-load figure (busload). The layout itself is hil/eha.dbc."""
