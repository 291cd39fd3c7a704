# The physical parameter set of the joint (docs/design.md, "Parameters"). SI units, pressures absolute.
# Values marked "assumed" are not given by the paper (its ref. [13] holds the rig's numbers);
# they form a self-consistent set close to the described hardware.
loop:
  period: 4.0e-4            # paper: all control operations at 0.4 ms

plant:
  gas:
    p_supply: 7.013e+5      # assumed: 6 bar gauge supply
    p_atm: 1.013e+5         # assumed: standard atmosphere
    temperature: 293.0      # assumed
    gas_constant: 287.0     # air
    kappa: 1.4              # air
    alpha: 1.2              # assumed: Richer & Hurmuzlu (2000) fit for piston motion
    alpha_in: 1.4           # assumed: Richer & Hurmuzlu (2000)
    alpha_out: 1.0          # assumed: Richer & Hurmuzlu (2000)
  cylinder:                 # assumed: like a Festo DSNU-10
    bore: 0.010             # assumed: A1 = 78.5 mm^2
    rod: 0.004              # assumed: Ar = 12.6 mm^2, A2 = 66.0 mm^2
    stroke: 0.050           # assumed
    dead_volume: 1.3e-6     # assumed: port + 0.2 m of 4 mm tube
    piston_mass: 0.015      # assumed
  valve:                    # assumed: like a Festo MPYE-5-M5
    # c_f A_max from the MPYE-5-M5 datasheet: nominal flow 100 l/min (ANR) at 6 bar supply
    # with a 1 bar drop. ANR (ISO 8778) is 100 kPa, 20 C: rho = 1e5 / (287 * 293.15) =
    # 1.1886 kg/m^3, so m_dot = 100e-3 / 60 * 1.1886 = 1.981e-3 kg/s. Through the fully
    # open path, (4) with P_u = 7.013e5, P_d = 6.013e5 Pa abs (ratio 0.857, subsonic):
    # m_dot / (c_f A) = P_u / sqrt(T) * Psi(0.857) = 7.013e5 / sqrt(293) * 0.02902
    # = 1188.8 kg/(s m^2), so c_f A_max = 1.981e-3 / 1188.8 = 1.666e-6 m^2 (1.688e-6 if
    # ANR is read as 1.013 bar). The earlier guess of 2 mm^2 gave 120 l/min ANR.
    # tests/test_flow.py computes the nominal flow through the model against the datasheet.
    area_max: 2.083e-6      # with c_f 0.8: c_f A_max = 1.666 mm^2 (datasheet, above)
    discharge_coefficient: 0.8   # assumed: only the product c_f A_max is known
    leak_fraction: 0.015    # assumed: 1.5 % of full area at the closed centre
    leak_overlap: 0.05      # assumed
    u_min: 0.0
    u_max: 10.0
    u_center: 5.0           # MPYE: 5 V = closed centre
    spool_frequency: 100.0  # assumed
    spool_damping: 0.7      # assumed
    flow_linear_above: 0.999  # regularisation of the flow function near a ratio of 1
    # safe_voltage: [5.0, 5.0]  # the one safe command of every fault and exit path; default:
    #                           # both valves at u_center (closed centre)
  link:
    pulley_radius: 0.018    # assumed: gives tau_max = r (F_max - F_min) = 0.522 N m as in the paper
    inertia: 3.0e-4         # assumed: pulley and link
    mass: 0.10              # assumed
    com_distance: 0.05      # assumed: gravity torque up to 0.049 N m
    gravity: 9.80665
  tendon:
    force_min: 5.0          # paper: no slack below 5 N
    force_max: 34.0         # paper: 6 bar
  end_stop:
    stiffness: 200.0        # assumed
    damping: 2.0            # assumed
    margin: 0.002           # assumed: stops engage 2 mm before the stroke ends
