;;; world.clp - the world model of one robot of the `clips` agent.
;;;
;;; The Python glue (sim_ctrl/agents/clips/robot.py) asserts these facts from
;;; the refbox's notifications (game_state, machine_info, order_info,
;;; ring_info, robot_info) and from teammates' team messages (claims, slide
;;; counts). Rules never assert world facts themselves; they read them in
;;; tasks.clp and recovery.clp. Names and states are strings, as on the wire.

(deftemplate game
  (slot time (type NUMBER) (default 0.0))
  (slot end (type NUMBER) (default 900.0)))       ; last second a delivery registers

(deftemplate me
  (slot name (type STRING))                       ; "C-R1"
  (slot number (type INTEGER))
  (slot in-field (type SYMBOL) (allowed-symbols FALSE TRUE) (default FALSE))
  (slot holding (type SYMBOL) (allowed-symbols FALSE TRUE) (default FALSE))
  (slot piece-at (type STRING) (default ""))       ; a machine holding our piece
  (slot left-prepared (type STRING) (default ""))) ; a machine our dropped put left PREPARED

(deftemplate machine
  (slot name (type STRING))
  (slot type (type STRING))                       ; BS RS CS DS
  (slot state (type STRING)))                     ; IDLE BROKEN ... DOWN

(deftemplate order
  (slot id (type INTEGER))
  (slot complexity (type STRING))                 ; C0 .. C3
  (slot base (type STRING))
  (slot cap (type STRING))
  (slot begin (type NUMBER))
  (slot end (type NUMBER))
  (slot gate (type INTEGER))
  (slot points (type NUMBER))                     ; what a delivery in its window pays
  (slot estimate (type NUMBER))                   ; seconds from taking it to the DS
  (slot cap-part (type NUMBER) (default 0.0)))    ; of which buffering the cap

;;; One unit of an order still to deliver: units delivered+1 .. requested.
(deftemplate order-unit
  (slot order (type INTEGER))
  (slot unit (type INTEGER)))

;;; The ring colours of an order, in mounting order: asserted once, never retracted.
;;; Order facts are retracted and asserted again whenever an order changes, and
;;; the CLIPS of clipspy 1.0.6 (6.4.2) never returns the memory of a multifield in
;;; a retracted fact (~40 bytes each; "[ENVRNMNT8] Environment data not fully
;;; deallocated" when the environment is destroyed): so no retracted fact holds one.
(deftemplate order-rings
  (slot order (type INTEGER))
  (multislot rings (type STRING)))

(deftemplate ring-station
  (slot name (type STRING))
  (multislot colors (type STRING)))

(deftemplate ring-cost
  (slot color (type STRING))
  (slot bases (type INTEGER)))

(deftemplate cap-station
  (slot name (type STRING))
  (slot color (type STRING)))

;;; A resource held by a robot of the team (an order unit "order-3-1", a
;;; machine "C-CS1"): the team channel's winner of every claim, see claims in
;;; robot.py. Our own claims are among them.
(deftemplate claim
  (slot resource (type STRING))
  (slot robot (type INTEGER)))

;;; What the team channel says is stocked: the bases on a ring station's slide,
;;; a cap buffered in a cap station (see Board in robot.py).
(deftemplate slide
  (slot station (type STRING))
  (slot bases (type INTEGER)))

(deftemplate cap-buffered
  (slot station (type STRING)))

;;; A machine to stay away from until a time (the other team blocked a side).
(deftemplate avoid
  (slot machine (type STRING))
  (slot until (type NUMBER)))

(deftemplate settings
  (slot start-margin (type NUMBER) (default 40.0)) ; start a product this early
  (slot max-slide (type INTEGER) (default 3))
  (slot ds-time (type NUMBER) (default 30.0)))     ; mean DS processing: a delivery
                                                   ; registers this long after the put
