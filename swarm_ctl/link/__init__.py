"""MAVLink link layer: UDP transport (:mod:`.transport`) and the agent's vehicle link."""
