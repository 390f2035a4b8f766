;;; recovery.clp - what a failed step means.
;;;
;;; A grab that missed or a side taken by another robot is retried a few
;;; times (a blocked side after a pause, and the machine avoided for a while
;;; when the other team blocks it); a put that dropped the piece, a broken
;;; machine, a lost claim or a step out of tries abandon the task: its order
;;; unit is released for the team, and the robot disposes of what it holds
;;; before it chooses again (tasks.clp).

(defglobal ?*max-tries* = 3)
(defglobal ?*cooldown* = 20.0)   ; game seconds an abandoned order unit is not chosen again

(deffunction retryable (?reason)
  (or (str-index "missed" ?reason)
      (str-index "occupied" ?reason)
      (str-index "not taken" ?reason)
      (str-index "timed out" ?reason)))

(defrule retry-failed-step
  ?r <- (step-result (task ?task) (seq ?seq) (ok FALSE) (reason ?why&:(retryable ?why)))
  ?s <- (step (task ?task) (seq ?seq) (state RUNNING) (tries ?n&:(< (+ ?n 1) ?*max-tries*)))
  (game (time ?now))
  =>
  (retract ?r)
  (modify ?s (state PENDING) (tries (+ ?n 1)) (not-before (+ ?now 3.0))))

(defrule avoid-a-machine-the-other-team-blocks
  (declare (salience 10))
  (step-result (task ?task) (seq ?seq) (ok FALSE)
               (reason ?why&:(str-index "the other team" ?why)))
  (step (task ?task) (seq ?seq) (state RUNNING) (machine ?m&~""))
  (game (time ?now))
  =>
  (assert (avoid (machine ?m) (until (+ ?now 20.0)))))

(defrule abandon-task
  (declare (salience -5))
  ?r <- (step-result (task ?task) (seq ?seq) (ok FALSE))
  ?s <- (step (task ?task) (seq ?seq) (state RUNNING))
  ?t <- (task (id ?task) (resource ?res) (state ACTIVE))
  (game (time ?now))
  =>
  (retract ?r)
  (modify ?s (state FAILED))
  (modify ?t (state FAILED))
  (assert (cooldown (resource ?res) (until (+ ?now ?*cooldown*))))
  (assert (outbox (kind release) (resource ?res))))

(defrule forget-expired-cooldown
  (declare (salience -20))
  (game (time ?now))
  ?c <- (cooldown (until ?t&:(< ?t ?now)))
  =>
  (retract ?c))

(defrule forget-stale-results
  (declare (salience -20))
  ?r <- (step-result)
  =>
  (retract ?r))

(defrule forget-expired-avoidance
  (declare (salience -20))
  (game (time ?now))
  ?a <- (avoid (until ?t&:(< ?t ?now)))
  =>
  (retract ?a))
