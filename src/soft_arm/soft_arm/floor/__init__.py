"""The DDS floor: the distributed system's transport and lockstep handshake, with no physics and
no law (issue 11). `soft-arm bench` runs it beside the real system; their ratio says how much of
the lockstep rate the nodes' own work costs.

A *twin* of every per-step process (``floor.ros``), each a real process talking over real DDS:

- ``driver_node`` (node ``simulator``): the real simulator's wire (``/clock``, the eight
  ``<ns>/segment_<k>/state`` JointStates with the names and array lengths of the arm's nodes,
  ``<ns>/backbone`` every sample, ``<ns>/markers`` every ``visualization_every`` samples,
  ``/diagnostics``, ``<ns>/description``, the driver heartbeat), its start-up rule
  (cosserat_sim.ros.startup, the same wait list as soft_arm.launcher) and its lockstep: sample
  i goes out once the recorder acknowledged sample i - ``record_window``, step i -> i+1 once
  every segment answered sample i with its stamp. No rod: the messages are serialized once with
  the project's CDR encoders (the real nodes' hot path publishes bytes too) and only their
  stamps change.
- ``controller_node`` (node ``segment_controller_<k>``): subscribes to what a real controller
  subscribes to (its state, raw, its reference, /clock) and answers each state with pre-built
  command bytes (the arm's actuation names, zero effort) stamped with the state's stamp. No law.
- ``recorder_node`` (node ``recorder``): the real recorder's subscriptions (raw CDR, the same QoS
  and depth, the same graph discovery) and acknowledgements (``<ns>/recorder/ack``: the newest
  stamp held from every segment); it counts what arrives and writes nothing.

Every twin uses the project's own transport settings: wire topic names, ``qos_profile``,
``leased_qos``, ``make_executor`` (the EventsExecutor by default), ``spin_until``. With command
authentication on (as soft_arm.launcher runs the system) each state and command carries a
``header.frame_id`` of the tag's length, so the messages have the real sizes; the twins compute
no HMAC. The lockstep bookkeeping is plain Python in ``lockstep``, the processes are started and
ended (by PID) by ``run``.
"""
