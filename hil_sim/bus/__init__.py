"""The bench's virtual CAN bus: python-can interface ``hilsim`` (:mod:`.client`), its server
(:mod:`.server`: :mod:`.admission`, :mod:`.sessions`, :mod:`.barrier`, :mod:`.delivery`,
:mod:`.requests`; :mod:`.peer`) with the medium model (:mod:`.medium`, :mod:`.timing`,
:mod:`.frame`), the simulation clock (:mod:`.clock`), medium faults (:mod:`.medium_faults`),
the wire format (:mod:`.protocol`), a control client (:mod:`.control`) and in-process links
for nodes that run in the server's own thread (:mod:`.local`, the in-process bench)."""
