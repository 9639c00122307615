"""Put the terrain FMU under a different body through an SSP: a ball FMU (examples/ball_slave.py)
connected to fmus/terrain.fmu, run with fmpy's simulate_ssp; plots force against penetration.

    python examples/ball_on_terrain_ssp.py [--out results/ball_on_terrain/ball_on_terrain.png]

Any FMU that outputs foot_x, foot_y, foot_vy and takes F_g can stand in for the ball.
"""
import argparse
import os
import tempfile
import zipfile

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from fmpy.ssp.simulation import simulate_ssp
from fmpy.ssp.ssd import read_ssd
from pythonfmu import FmuBuilder

HERE = os.path.dirname(os.path.abspath(__file__))
SSD = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription version="1.0" name="ball_on_terrain"
    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
    xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon">
  <ssd:System name="ball_on_terrain">
    <ssd:Elements>
      <ssd:Component name="ball" source="resources/ball.fmu" type="application/x-fmu-sharedlibrary">
        <ssd:Connectors>
          <ssd:Connector name="F_g" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="foot_x" kind="output"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="foot_y" kind="output"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="foot_vy" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
      </ssd:Component>
      <ssd:Component name="terrain" source="resources/terrain.fmu" type="application/x-fmu-sharedlibrary">
        <ssd:Connectors>
          <ssd:Connector name="foot_x" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="foot_y" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="foot_vy" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="F_g" kind="output"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="depth" kind="output"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="surface_y" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
      </ssd:Component>
    </ssd:Elements>
    <ssd:Connections>
      <ssd:Connection startElement="ball" startConnector="foot_x" endElement="terrain" endConnector="foot_x"/>
      <ssd:Connection startElement="ball" startConnector="foot_y" endElement="terrain" endConnector="foot_y"/>
      <ssd:Connection startElement="ball" startConnector="foot_vy" endElement="terrain" endConnector="foot_vy"/>
      <ssd:Connection startElement="terrain" startConnector="F_g" endElement="ball" endConnector="F_g"/>
    </ssd:Connections>
  </ssd:System>
  <ssd:DefaultExperiment startTime="0" stopTime="0.5"/>
</ssd:SystemStructureDescription>
"""


def build_ssp(terrain_fmu, out_dir):
    ball_fmu = FmuBuilder.build_FMU(os.path.join(HERE, "ball_slave.py"), dest=out_dir)
    path = os.path.join(out_dir, "ball_on_terrain.ssp")
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("SystemStructure.ssd", SSD)
        zf.write(ball_fmu, "resources/ball.fmu")
        zf.write(terrain_fmu, "resources/terrain.fmu")
    read_ssd(path, validate=True)
    return path


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--terrain", default="fmus/terrain.fmu", help="the terrain FMU (default: fmus/terrain.fmu)")
    ap.add_argument("--out", default=os.path.join("results", "ball_on_terrain", "ball_on_terrain.png"),
                    help="the figure to write (default: results/ball_on_terrain/ball_on_terrain.png)")
    args = ap.parse_args(argv)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        path = build_ssp(args.terrain, tmp)
        # fmpy applies a parameter set passed here (parameters are `component.variable`)
        res = simulate_ssp(path, stop_time=0.5, step_size=1e-5)
    F, depth = res["terrain.F_g"], res["terrain.depth"]
    fig, ax = plt.subplots(figsize=(6, 4.5))
    sel = F > 0
    ax.plot(depth[sel] * 1e3, F[sel])
    ax.set_xlabel("penetration [mm]")
    ax.set_ylabel("ground force F_g [N]")
    ax.set_title("a ball FMU on terrain.fmu through an SSP (fmpy simulate_ssp)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print("peak force %.1f N at %.2f mm; crater %.2f mm -> %s" % (F.max(), 1e3 * depth[F.argmax()],
                                                                -1e3 * res["terrain.surface_y"][-1], args.out))
    return res


if __name__ == "__main__":
    main()
