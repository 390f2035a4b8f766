# PDDL operator -> skill string template for our domain (skills docs/protocol.md).
#
# Read by sim_ctrl.agents.pddl.mapping (ActionMapping.packaged); the syntax is
# described in that module's docstring. Keys are lower-case operator names as
# ROSPlan passes them; ?(name)M substitutes the operator parameter ?name, whose
# value arrives in lower case: S and Y upper-case it, s and y keep it.
#
# Object naming the domain and problem must follow for these templates:
#   robots        r-1, r-2, r-3 (enter-field staggers them by 3 s; any other
#                 name fails to translate, loudly)
#   team colors   cyan, magenta
#   machines      navgraph machine names, e.g. c-bs, c-cs1, m-rs2 -> "C-BS"
#   locations     navgraph node names, e.g. c-bs-i, c-cs1-o -> "C-BS-I"; the
#                 start location `start` is never a move target
#   mps sides     input, output (passed on in lower case, as §8 writes them)
#   shelf spots   left, middle, right -> "LEFT"
#
# The prepare actions (prepare-bs, prepare-rs, prepare-cs, prepare-ds) are not
# skills and are deliberately absent: the agent sends them to the referee as
# prepare_machine requests, the second dispatcher of ROSPlan.
#
# Templates are single-quoted: they contain double quotes, and a plain scalar
# would break on a ": " or " #" added later.

enter-field: 'drive_into_field{team=?(team-color)S, wait=?(r/^R-1$/0.0/|/^R-2$/3.0/|/^R-3$/6.0/)f}'
move: 'ppgoto{place=?(to)S}'
wp-get-shelf: 'get_product_from{place=?(m)S, shelf=?(spot)S}'
wp-get: 'get_product_from{place=?(m)S, side=?(side)s}'
wp-put: 'bring_product_to{place=?(m)S, side="input"}'
wp-put-slide-cc: 'bring_product_to{place=?(m)S, side="input", slide=true}'
wp-discard: 'ax12gripper{command="OPEN"}'
