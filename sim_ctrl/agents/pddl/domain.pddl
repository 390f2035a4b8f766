; rcll-production-strips: the RCLL production phase for the `pddl` agent.
;
; Follows the skill operators of rc11-sim-ctrl's PDDL domain (enter-field, move, wp-get-shelf, wp-get,
; wp-put, wp-put-slide-cc, wp-discard: same names and parameter lists, which
; action_mapping.yaml turns into skill strings) and the machine
; model of rc11-sim-ctrl's ROSPlan domain: prepare actions (prepare-bs,
; prepare-cs-retrieve, prepare-cs-mount, prepare-rs, prepare-ds), machine
; processes, ring-num counters for the ring station slides, order facts.
;
; What it simplifies, to stay inside pyperplan 2.1 (STRIPS with :typing and
; constants: conjunctive positive preconditions, no numbers, no durations,
; no conditional or quantified effects):
; - No time: no durations, delivery windows or travel costs. The agent picks
;   the order and holds the product until its window before the DS.
; - Where a robot is: `at` names a location (a navgraph node or START).
;   `approach` (bookkeeping, not a skill) turns "at the location of an MPS
;   side" into `at-side`, which prepares need and manipulations use up, so
;   a robot moves (and approaches) again before it handles the next piece.
; - Machine processes (bs-dispense, cs-retrieve-cap, cs-mount-cap,
;   rs-mount-ring, rs-spoil, fulfill-order, ds-consume) are what the referee's
;   machines do; the dispatcher waits for them in the machine states instead
;   of sending anything. rs-spoil and ds-consume let a plan clear a machine
;   left PREPARED for something no plan brings.
; - A workpiece's rings count relative to the one order the problem is
;   about: (wp-rings ?wp ?n) says its first n rings are that order's first n.
;   A piece that fits no order has no wp-rings fact: it can only be
;   discarded, fed to a slide or used to clear a machine.
; - prepare-rs books the ring's additional bases off the slide counter (the
;   station checks them when the piece arrives and uses them when it is
;   done); BROKEN and DOWN are states no action accepts.
; - The BS dispenses only colours the problem lists as (base-wanted ?bc), and
;   a problem has one order, one to three robots and only the machines its
;   goal needs: pyperplan grounds and searches it in milliseconds.
(define (domain rcll-production-strips)
  (:requirements :strips :typing)

  (:types
    robot team-color location mps mps-typename mps-statename mps-side
    shelf-spot workpiece base-color ring-color cap-color ring-num order
    ds-gate cs-operation - object
    cap-carrier - workpiece
    product-base-color - base-color
    product-cap-color - cap-color)

  (:constants
    START - location
    BS CS RS DS - mps-typename
    IDLE PREPARED PROCESSING READY-AT-OUTPUT BROKEN DOWN - mps-statename
    INPUT OUTPUT - mps-side
    LEFT MIDDLE RIGHT - shelf-spot
    ZERO ONE TWO THREE - ring-num
    BASE_RED BASE_BLACK BASE_SILVER - product-base-color
    BASE_CLEAR - base-color
    CAP_BLACK CAP_GREY - product-cap-color
    CAP_NONE - cap-color
    RING_BLUE RING_GREEN RING_ORANGE RING_YELLOW - ring-color
    GATE-1 GATE-2 GATE-3 - ds-gate
    CS_RETRIEVE CS_MOUNT - cs-operation)

  (:predicates
    (robot-waiting ?r - robot)
    (entered-field ?r - robot)
    (robot-team ?r - robot ?tc - team-color)
    (at ?r - robot ?l - location)
    (unaligned ?r - robot)
    (at-side ?r - robot ?m - mps ?side - mps-side)
    (side-location ?m - mps ?side - mps-side ?l - location)
    (has-side ?m - mps ?side - mps-side)
    (can-hold ?r - robot)
    (holding ?r - robot ?wp - workpiece)
    (mps-type ?m - mps ?t - mps-typename)
    (mps-state ?m - mps ?s - mps-statename)
    (bs-prepared ?m - mps ?side - mps-side ?bc - product-base-color)
    (cs-prepared-for ?m - mps ?op - cs-operation)
    (cs-buffered ?m - mps ?cap - product-cap-color)
    (cs-empty ?m - mps)
    (rs-ring-spec ?m - mps ?col - ring-color ?req - ring-num)
    (rs-has-color ?m - mps ?col - ring-color)
    (rs-filled-with ?m - mps ?n - ring-num)
    (rs-prepared-color ?m - mps ?col - ring-color)
    (rs-inc ?summand ?sum - ring-num)
    (rs-sub ?minuend ?subtrahend ?difference - ring-num)
    (ds-prepared-gate ?m - mps ?g - ds-gate)
    (order-base-color ?o - order ?bc - product-base-color)
    (order-ring ?o - order ?pos - ring-num ?col - ring-color)
    (order-ring-count ?o - order ?n - ring-num)
    (order-cap-color ?o - order ?cap - product-cap-color)
    (order-gate ?o - order ?g - ds-gate)
    (order-fulfilled ?o - order)
    (wp-unused ?wp - workpiece)
    (base-wanted ?bc - product-base-color)
    (wp-usable ?wp - workpiece)
    (wp-at ?wp - workpiece ?m - mps ?side - mps-side)
    (wp-on-shelf ?wp - workpiece ?m - mps ?spot - shelf-spot)
    (wp-base-color ?wp - workpiece ?bc - base-color)
    (wp-rings ?wp - workpiece ?n - ring-num)
    (wp-cap-color ?wp - workpiece ?cap - cap-color))

  ; ---- robots (skills, docs/protocol.md) ---------------------------------------
  (:action enter-field
    :parameters (?r - robot ?team-color - team-color)
    :precondition (and (robot-waiting ?r) (robot-team ?r ?team-color))
    :effect (and (not (robot-waiting ?r)) (entered-field ?r) (at ?r START) (unaligned ?r)))

  (:action move
    :parameters (?r - robot ?from - location ?to - location)
    :precondition (and (entered-field ?r) (at ?r ?from) (unaligned ?r))
    :effect (and (not (at ?r ?from)) (at ?r ?to)))

  ; Bookkeeping, not a skill: the robot stands at the location of an MPS side.
  (:action approach
    :parameters (?r - robot ?l - location ?m - mps ?side - mps-side)
    :precondition (and (at ?r ?l) (unaligned ?r) (side-location ?m ?side ?l))
    :effect (and (not (unaligned ?r)) (at-side ?r ?m ?side)))

  (:action wp-get-shelf
    :parameters (?r - robot ?cc - cap-carrier ?m - mps ?spot - shelf-spot)
    :precondition (and (at-side ?r ?m INPUT) (wp-on-shelf ?cc ?m ?spot) (can-hold ?r))
    :effect (and (not (at-side ?r ?m INPUT)) (unaligned ?r)
                 (not (wp-on-shelf ?cc ?m ?spot)) (not (can-hold ?r))
                 (holding ?r ?cc) (wp-usable ?cc)))

  (:action wp-get
    :parameters (?r - robot ?wp - workpiece ?m - mps ?side - mps-side)
    :precondition (and (has-side ?m ?side) (at-side ?r ?m ?side) (can-hold ?r)
                       (wp-at ?wp ?m ?side) (mps-state ?m READY-AT-OUTPUT))
    :effect (and (not (at-side ?r ?m ?side)) (unaligned ?r)
                 (not (wp-at ?wp ?m ?side)) (not (can-hold ?r)) (holding ?r ?wp)
                 (not (mps-state ?m READY-AT-OUTPUT)) (mps-state ?m IDLE)))

  (:action wp-put
    :parameters (?r - robot ?wp - workpiece ?m - mps)
    :precondition (and (at-side ?r ?m INPUT) (mps-state ?m PREPARED) (holding ?r ?wp)
                       (wp-usable ?wp))
    :effect (and (not (at-side ?r ?m INPUT)) (unaligned ?r)
                 (not (holding ?r ?wp)) (can-hold ?r) (wp-at ?wp ?m INPUT)
                 (not (mps-state ?m PREPARED)) (mps-state ?m PROCESSING)))

  (:action wp-put-slide-cc
    :parameters (?r - robot ?wp - workpiece ?m - mps ?rs-before ?rs-after - ring-num)
    :precondition (and (mps-type ?m RS) (at-side ?r ?m INPUT) (holding ?r ?wp)
                       (rs-filled-with ?m ?rs-before) (rs-inc ?rs-before ?rs-after))
    :effect (and (not (at-side ?r ?m INPUT)) (unaligned ?r)
                 (not (holding ?r ?wp)) (can-hold ?r) (not (wp-usable ?wp))
                 (not (rs-filled-with ?m ?rs-before)) (rs-filled-with ?m ?rs-after)))

  (:action wp-discard
    :parameters (?r - robot ?cc - workpiece)
    :precondition (holding ?r ?cc)
    :effect (and (not (holding ?r ?cc)) (can-hold ?r) (not (wp-usable ?cc))))

  ; ---- prepares (messages to the referee; the dispatcher verifies them) ---
  (:action prepare-bs
    :parameters (?r - robot ?m - mps ?side - mps-side ?bc - product-base-color)
    :precondition (and (mps-type ?m BS) (mps-state ?m IDLE) (at-side ?r ?m ?side)
                       (base-wanted ?bc))
    :effect (and (not (mps-state ?m IDLE)) (mps-state ?m PROCESSING)
                 (bs-prepared ?m ?side ?bc)))

  (:action prepare-cs-retrieve
    :parameters (?r - robot ?m - mps)
    :precondition (and (mps-type ?m CS) (mps-state ?m IDLE) (cs-empty ?m)
                       (at-side ?r ?m INPUT))
    :effect (and (not (mps-state ?m IDLE)) (mps-state ?m PREPARED)
                 (cs-prepared-for ?m CS_RETRIEVE)))

  (:action prepare-cs-mount
    :parameters (?r - robot ?m - mps ?cap - product-cap-color)
    :precondition (and (mps-type ?m CS) (mps-state ?m IDLE) (cs-buffered ?m ?cap)
                       (at-side ?r ?m INPUT))
    :effect (and (not (mps-state ?m IDLE)) (mps-state ?m PREPARED)
                 (cs-prepared-for ?m CS_MOUNT)))

  (:action prepare-rs
    :parameters (?r - robot ?m - mps ?col - ring-color ?rs-before ?rs-after ?req - ring-num)
    :precondition (and (mps-type ?m RS) (mps-state ?m IDLE) (at-side ?r ?m INPUT)
                       (rs-ring-spec ?m ?col ?req) (rs-filled-with ?m ?rs-before)
                       (rs-sub ?rs-before ?req ?rs-after))
    :effect (and (not (mps-state ?m IDLE)) (mps-state ?m PREPARED)
                 (rs-prepared-color ?m ?col)
                 (not (rs-filled-with ?m ?rs-before)) (rs-filled-with ?m ?rs-after)))

  (:action prepare-ds
    :parameters (?r - robot ?m - mps ?gate - ds-gate)
    :precondition (and (mps-type ?m DS) (mps-state ?m IDLE) (at-side ?r ?m INPUT))
    :effect (and (not (mps-state ?m IDLE)) (mps-state ?m PREPARED)
                 (ds-prepared-gate ?m ?gate)))

  ; ---- machine processes (the dispatcher waits for them) -------------------
  (:action bs-dispense
    :parameters (?m - mps ?side - mps-side ?wp - workpiece ?bc - product-base-color)
    :precondition (and (mps-type ?m BS) (mps-state ?m PROCESSING)
                       (bs-prepared ?m ?side ?bc) (wp-unused ?wp))
    :effect (and (not (bs-prepared ?m ?side ?bc))
                 (not (mps-state ?m PROCESSING)) (mps-state ?m READY-AT-OUTPUT)
                 (not (wp-unused ?wp)) (wp-usable ?wp) (wp-at ?wp ?m ?side)
                 (wp-base-color ?wp ?bc) (wp-rings ?wp ZERO) (wp-cap-color ?wp CAP_NONE)))

  (:action cs-retrieve-cap
    :parameters (?m - mps ?cc - workpiece ?cap - product-cap-color)
    :precondition (and (mps-type ?m CS) (mps-state ?m PROCESSING) (cs-prepared-for ?m CS_RETRIEVE)
                       (cs-empty ?m) (wp-at ?cc ?m INPUT) (wp-cap-color ?cc ?cap))
    :effect (and (not (cs-prepared-for ?m CS_RETRIEVE))
                 (not (mps-state ?m PROCESSING)) (mps-state ?m READY-AT-OUTPUT)
                 (not (cs-empty ?m)) (cs-buffered ?m ?cap)
                 (not (wp-at ?cc ?m INPUT)) (wp-at ?cc ?m OUTPUT)
                 (not (wp-cap-color ?cc ?cap)) (wp-cap-color ?cc CAP_NONE)))

  (:action cs-mount-cap
    :parameters (?m - mps ?wp - workpiece ?cap - product-cap-color)
    :precondition (and (mps-type ?m CS) (mps-state ?m PROCESSING) (cs-prepared-for ?m CS_MOUNT)
                       (cs-buffered ?m ?cap) (wp-at ?wp ?m INPUT) (wp-cap-color ?wp CAP_NONE))
    :effect (and (not (cs-prepared-for ?m CS_MOUNT))
                 (not (mps-state ?m PROCESSING)) (mps-state ?m READY-AT-OUTPUT)
                 (not (cs-buffered ?m ?cap)) (cs-empty ?m)
                 (not (wp-at ?wp ?m INPUT)) (wp-at ?wp ?m OUTPUT)
                 (not (wp-cap-color ?wp CAP_NONE)) (wp-cap-color ?wp ?cap)))

  (:action rs-mount-ring
    :parameters (?m - mps ?wp - workpiece ?o - order ?col - ring-color ?done ?next - ring-num)
    :precondition (and (mps-type ?m RS) (rs-has-color ?m ?col)
                       (mps-state ?m PROCESSING) (rs-prepared-color ?m ?col)
                       (wp-at ?wp ?m INPUT) (wp-cap-color ?wp CAP_NONE)
                       (wp-rings ?wp ?done) (rs-inc ?done ?next) (order-ring ?o ?next ?col))
    :effect (and (not (rs-prepared-color ?m ?col))
                 (not (mps-state ?m PROCESSING)) (mps-state ?m READY-AT-OUTPUT)
                 (not (wp-at ?wp ?m INPUT)) (wp-at ?wp ?m OUTPUT)
                 (not (wp-rings ?wp ?done)) (wp-rings ?wp ?next)))

  ; The ring goes onto any other piece too, which then fits no order: how an RS
  ; left PREPARED with a colour no plan needs next is cleared.
  (:action rs-spoil
    :parameters (?m - mps ?wp - workpiece ?col - ring-color ?n - ring-num)
    :precondition (and (mps-type ?m RS) (rs-has-color ?m ?col)
                       (mps-state ?m PROCESSING) (rs-prepared-color ?m ?col)
                       (wp-at ?wp ?m INPUT) (wp-rings ?wp ?n))
    :effect (and (not (rs-prepared-color ?m ?col))
                 (not (mps-state ?m PROCESSING)) (mps-state ?m READY-AT-OUTPUT)
                 (not (wp-at ?wp ?m INPUT)) (wp-at ?wp ?m OUTPUT)
                 (not (wp-rings ?wp ?n))))

  (:action fulfill-order
    :parameters (?m - mps ?wp - workpiece ?o - order ?gate - ds-gate
                 ?bc - product-base-color ?cap - product-cap-color ?n - ring-num)
    :precondition (and (mps-type ?m DS) (mps-state ?m PROCESSING) (wp-at ?wp ?m INPUT)
                       (ds-prepared-gate ?m ?gate) (order-gate ?o ?gate)
                       (order-base-color ?o ?bc) (wp-base-color ?wp ?bc)
                       (order-cap-color ?o ?cap) (wp-cap-color ?wp ?cap)
                       (order-ring-count ?o ?n) (wp-rings ?wp ?n))
    :effect (and (not (ds-prepared-gate ?m ?gate))
                 (not (mps-state ?m PROCESSING)) (mps-state ?m IDLE)
                 (not (wp-at ?wp ?m INPUT)) (not (wp-usable ?wp))
                 (order-fulfilled ?o)))

  ; The DS takes any other piece too: how a DS left PREPARED for the wrong gate
  ; is cleared (rules §3.7: only an unprepared DS breaks).
  (:action ds-consume
    :parameters (?m - mps ?wp - workpiece)
    :precondition (and (mps-type ?m DS) (mps-state ?m PROCESSING) (wp-at ?wp ?m INPUT))
    :effect (and (not (mps-state ?m PROCESSING)) (mps-state ?m IDLE)
                 (not (wp-at ?wp ?m INPUT)) (not (wp-usable ?wp)))))
