"""A variant of a SPADE frame model whose highlight map is sharpened after the network: the
output becomes x + f(h) (diffuse - x), f = g(h) / h, g = clamp((h - a) / (b - a), 0, 1), i.e. a
pixel with map b or more gets the network's whole correction (x + delta) instead of the share
h of it. A probe for docs/realworld.md (twenty-second session), not a shipped method.

  python map_gain.py MODEL.onnx OUT.onnx A B      (needs the onnx package: $HOME/.cache/spade/pyonnx)
"""
import sys
import onnx
from onnx import helper, TensorProto

src, dst, a, b = sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
if not 0.0 <= a < b <= 1.0:
    sys.exit(f"map_gain: need 0 <= A < B <= 1, got {a} {b}")
m = onnx.load(src)
g = m.graph
xin = g.input[0].name
d_old, h_old = g.output[0].name, g.output[1].name
for n in g.node:
    for lst in (n.output, n.input):
        for i, o in enumerate(lst):
            if o == d_old:
                lst[i] = "raw_diffuse"
            elif o == h_old:
                lst[i] = "raw_highlight"


def const(name, v):
    return helper.make_node("Constant", [], [name], value=helper.make_tensor(name + "_t", TensorProto.FLOAT, [], [v]))


g.node.extend([
    const("g_a", a), const("g_ba", b - a), const("g_zero", 0.0), const("g_one", 1.0), const("g_eps", 1e-6),
    helper.make_node("Sub", ["raw_highlight", "g_a"], ["g_t0"]),
    helper.make_node("Div", ["g_t0", "g_ba"], ["g_t1"]),
    helper.make_node("Clip", ["g_t1", "g_zero", "g_one"], [h_old]),
    helper.make_node("Max", ["raw_highlight", "g_eps"], ["g_hs"]),
    helper.make_node("Div", [h_old, "g_hs"], ["g_f"]),
    helper.make_node("Sub", ["raw_diffuse", xin], ["g_dx"]),
    helper.make_node("Mul", ["g_dx", "g_f"], ["g_fdx"]),
    helper.make_node("Add", [xin, "g_fdx"], [d_old]),
])
onnx.checker.check_model(m)
onnx.save(m, dst)
print("map_gain: wrote", dst)
