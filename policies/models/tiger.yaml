# The tiger problem (Kaelbling, Littman & Cassandra 1998) with its reward split in two.
#
# A tiger is behind one of two doors, treasure behind the other. Listening tells which
# door the tiger is behind, correctly 85 % of the time, and costs 1. Opening a door ends
# the episode: the problem restarts with the tiger placed at random. The classic single
# reward is +10 for the treasure door, -100 for the tiger door and -1 per listen.
#
# Here that reward is two objectives, and the classic reward is exactly
#   reward = treasure - harm
# (tests/policies/test_mrpomdp.py checks it against tiger.pomdp, the classic file):
#   treasure (max): 10 per treasure door opened;
#   harm (min):     100 per tiger door opened (injuries) + 1 per listen (effort).
# The trade-off is between opening doors often (more treasure, more injuries) and
# listening longer (fewer injuries, more listening, slower treasure).
name: tiger
description: >
  Two-objective tiger problem: the classic reward split into treasure found (max) and
  harm, i.e. injuries plus listening effort (min); classic reward = treasure - harm.
parameters:
  # P(hearing the tiger behind the door it really is behind), classic value.
  listening_accuracy: &accuracy 0.85
discount: 0.95                      # the classic discount
states: [tiger-left, tiger-right]
actions: [listen, open-left, open-right]
observations: [hear-left, hear-right]
objectives:
  - name: treasure
    sense: max
    unit: coins
    description: 10 for every door opened onto the treasure
  - name: harm
    sense: min
    unit: cost units
    description: 100 for every door opened onto the tiger, plus 1 for every listen
start: uniform
transitions:
  listen: identity                  # listening leaves the tiger where it is
  "*": uniform                      # opening a door restarts the problem
observation_probs:
  listen:
    tiger-left: {hear-left: *accuracy, hear-right: rest}
    tiger-right: {hear-right: *accuracy, hear-left: rest}
  "*": uniform                      # after opening a door nothing is learnt
rewards:
  - {objective: treasure, action: open-left, from: tiger-right, value: 10}
  - {objective: treasure, action: open-right, from: tiger-left, value: 10}
  - {objective: harm, action: open-left, from: tiger-left, value: 100}
  - {objective: harm, action: open-right, from: tiger-right, value: 100}
  - {objective: harm, action: listen, value: 1}
