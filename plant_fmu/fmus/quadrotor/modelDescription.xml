<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="quadrotor" guid="{5c0f3f4e-8a1d-4c1b-9a53-3f1e2d7b6a01}"
  description="Nonlinear quadrotor (Corke parameters) with transformation T and feedback-linearized attitude control; input is a world-frame acceleration command. Optional, off by default: rotors with first-order motors (RotorS time constant) and Corke speed limits, a command delay and lag, mean wind with Dryden turbulence (MIL-F-8785C) through quadratic drag"
  generationTool="quadrotor-hybrid plant_fmu (hand-written C)" variableNamingConvention="flat"
  numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="quadrotor" canHandleVariableCommunicationStepSize="true"
    canGetAndSetFMUstate="true" canSerializeFMUstate="true" canNotUseMemoryManagementFunctions="true"
    providesDirectionalDerivative="false" canInterpolateInputs="false" maxOutputDerivativeOrder="0">
    <SourceFiles>
      <File name="fmi2_cs.c"/>
      <File name="model.c"/>
    </SourceFiles>
  </CoSimulation>
  <UnitDefinitions>
    <Unit name="m"><BaseUnit m="1"/></Unit>
    <Unit name="m/s"><BaseUnit m="1" s="-1"/></Unit>
    <Unit name="m/s2"><BaseUnit m="1" s="-2"/></Unit>
    <Unit name="rad"><BaseUnit rad="1"/></Unit>
    <Unit name="rad/s"><BaseUnit rad="1" s="-1"/></Unit>
    <Unit name="N"><BaseUnit kg="1" m="1" s="-2"/></Unit>
    <Unit name="kg"><BaseUnit kg="1"/></Unit>
    <Unit name="kg.m2"><BaseUnit kg="1" m="2"/></Unit>
    <Unit name="1/s"><BaseUnit s="-1"/></Unit>
    <Unit name="N/rad"><BaseUnit kg="1" m="1" s="-2" rad="-1"/></Unit>
    <Unit name="N.m/rad"><BaseUnit kg="1" m="2" s="-2" rad="-1"/></Unit>
    <Unit name="s"><BaseUnit s="1"/></Unit>
    <Unit name="1"><BaseUnit /></Unit>
    <Unit name="kg/m"><BaseUnit kg="1" m="-1"/></Unit>
    <Unit name="N.s2/rad2"><BaseUnit kg="1" m="1" rad="-2"/></Unit>
    <Unit name="N.m.s2/rad2"><BaseUnit kg="1" m="2" rad="-2"/></Unit>
  </UnitDefinitions>
  <LogCategories>
    <Category name="logStatusError" description="Calls that failed, and why"/>
    <Category name="logAll" description="Everything"/>
  </LogCategories>
  <DefaultExperiment startTime="0" stopTime="10" stepSize="0.005"/>
  <ModelVariables>
    <!-- 1 -->
    <ScalarVariable name="ax_cmd" valueReference="0" description="Commanded world-frame acceleration, x" causality="input" variability="continuous">
      <Real unit="m/s2" start="0"/>
    </ScalarVariable>
    <!-- 2 -->
    <ScalarVariable name="ay_cmd" valueReference="1" description="Commanded world-frame acceleration, y" causality="input" variability="continuous">
      <Real unit="m/s2" start="0"/>
    </ScalarVariable>
    <!-- 3 -->
    <ScalarVariable name="az_cmd" valueReference="2" description="Commanded world-frame acceleration, z (up), gravity excluded" causality="input" variability="continuous">
      <Real unit="m/s2" start="0"/>
    </ScalarVariable>
    <!-- 4 -->
    <ScalarVariable name="yaw_cmd" valueReference="3" description="Commanded yaw angle psi" causality="input" variability="continuous">
      <Real unit="rad" start="0"/>
    </ScalarVariable>
    <!-- 5 -->
    <ScalarVariable name="x" valueReference="4" description="Position, x (world, ENU)" causality="output" variability="continuous" initial="calculated">
      <Real unit="m"/>
    </ScalarVariable>
    <!-- 6 -->
    <ScalarVariable name="y" valueReference="5" description="Position, y" causality="output" variability="continuous" initial="calculated">
      <Real unit="m"/>
    </ScalarVariable>
    <!-- 7 -->
    <ScalarVariable name="z" valueReference="6" description="Position, z (up)" causality="output" variability="continuous" initial="calculated">
      <Real unit="m"/>
    </ScalarVariable>
    <!-- 8 -->
    <ScalarVariable name="vx" valueReference="7" description="Velocity, x" causality="output" variability="continuous" initial="calculated">
      <Real unit="m/s"/>
    </ScalarVariable>
    <!-- 9 -->
    <ScalarVariable name="vy" valueReference="8" description="Velocity, y" causality="output" variability="continuous" initial="calculated">
      <Real unit="m/s"/>
    </ScalarVariable>
    <!-- 10 -->
    <ScalarVariable name="vz" valueReference="9" description="Velocity, z" causality="output" variability="continuous" initial="calculated">
      <Real unit="m/s"/>
    </ScalarVariable>
    <!-- 11 -->
    <ScalarVariable name="phi" valueReference="10" description="Roll angle (Z-X-Y Euler angles, R = Rz(psi) Rx(phi) Ry(theta))" causality="output" variability="continuous" initial="calculated">
      <Real unit="rad"/>
    </ScalarVariable>
    <!-- 12 -->
    <ScalarVariable name="theta" valueReference="11" description="Pitch angle" causality="output" variability="continuous" initial="calculated">
      <Real unit="rad"/>
    </ScalarVariable>
    <!-- 13 -->
    <ScalarVariable name="psi" valueReference="12" description="Yaw angle" causality="output" variability="continuous" initial="calculated">
      <Real unit="rad"/>
    </ScalarVariable>
    <!-- 14 -->
    <ScalarVariable name="p" valueReference="13" description="Body rate about x" causality="output" variability="continuous" initial="calculated">
      <Real unit="rad/s"/>
    </ScalarVariable>
    <!-- 15 -->
    <ScalarVariable name="q" valueReference="14" description="Body rate about y" causality="output" variability="continuous" initial="calculated">
      <Real unit="rad/s"/>
    </ScalarVariable>
    <!-- 16 -->
    <ScalarVariable name="r" valueReference="15" description="Body rate about z" causality="output" variability="continuous" initial="calculated">
      <Real unit="rad/s"/>
    </ScalarVariable>
    <!-- 17 -->
    <ScalarVariable name="thrust" valueReference="16" description="Collective thrust u1" causality="output" variability="continuous" initial="calculated">
      <Real unit="N"/>
    </ScalarVariable>
    <!-- 18 -->
    <ScalarVariable name="phi_des" valueReference="17" description="Roll requested by the transformation T" causality="output" variability="continuous" initial="calculated">
      <Real unit="rad"/>
    </ScalarVariable>
    <!-- 19 -->
    <ScalarVariable name="theta_des" valueReference="18" description="Pitch requested by the transformation T" causality="output" variability="continuous" initial="calculated">
      <Real unit="rad"/>
    </ScalarVariable>
    <!-- 20 -->
    <ScalarVariable name="mass" valueReference="19" description="Vehicle mass (Corke, mdl_quadrotor)" causality="parameter" variability="fixed" initial="exact">
      <Real unit="kg" start="4.0"/>
    </ScalarVariable>
    <!-- 21 -->
    <ScalarVariable name="Ixx" valueReference="20" description="Moment of inertia about body x" causality="parameter" variability="fixed" initial="exact">
      <Real unit="kg.m2" start="0.082"/>
    </ScalarVariable>
    <!-- 22 -->
    <ScalarVariable name="Iyy" valueReference="21" description="Moment of inertia about body y" causality="parameter" variability="fixed" initial="exact">
      <Real unit="kg.m2" start="0.082"/>
    </ScalarVariable>
    <!-- 23 -->
    <ScalarVariable name="Izz" valueReference="22" description="Moment of inertia about body z" causality="parameter" variability="fixed" initial="exact">
      <Real unit="kg.m2" start="0.149"/>
    </ScalarVariable>
    <!-- 24 -->
    <ScalarVariable name="arm_length" valueReference="23" description="Distance from the centre of gravity to a rotor" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m" start="0.315"/>
    </ScalarVariable>
    <!-- 25 -->
    <ScalarVariable name="g" valueReference="24" description="Gravitational acceleration" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m/s2" start="9.81"/>
    </ScalarVariable>
    <!-- 26 -->
    <ScalarVariable name="K_roll" valueReference="25" description="Rate feedback K2 of the linearized roll loop" causality="parameter" variability="fixed" initial="exact">
      <Real unit="1/s" start="-80.0"/>
    </ScalarVariable>
    <!-- 27 -->
    <ScalarVariable name="K_pitch" valueReference="26" description="Rate feedback K3 of the linearized pitch loop" causality="parameter" variability="fixed" initial="exact">
      <Real unit="1/s" start="-80.0"/>
    </ScalarVariable>
    <!-- 28 -->
    <ScalarVariable name="K_yaw" valueReference="27" description="Rate feedback K4 of the linearized yaw loop" causality="parameter" variability="fixed" initial="exact">
      <Real unit="1/s" start="-80.0"/>
    </ScalarVariable>
    <!-- 29 -->
    <ScalarVariable name="w_roll" valueReference="28" description="Proportional gain w2 of the roll loop" causality="parameter" variability="fixed" initial="exact">
      <Real unit="N/rad" start="414.51"/>
    </ScalarVariable>
    <!-- 30 -->
    <ScalarVariable name="w_pitch" valueReference="29" description="Proportional gain w3 of the pitch loop" causality="parameter" variability="fixed" initial="exact">
      <Real unit="N/rad" start="414.51"/>
    </ScalarVariable>
    <!-- 31 -->
    <ScalarVariable name="w_yaw" valueReference="30" description="Proportional gain w4 of the yaw loop" causality="parameter" variability="fixed" initial="exact">
      <Real unit="N.m/rad" start="237.3"/>
    </ScalarVariable>
    <!-- 32 -->
    <ScalarVariable name="thrust_to_weight" valueReference="31" description="Thrust limit as a multiple of the weight: u1 in [0, thrust_to_weight m g]" causality="parameter" variability="fixed" initial="exact">
      <Real unit="1" start="2.0"/>
    </ScalarVariable>
    <!-- 33 -->
    <ScalarVariable name="tilt_max" valueReference="32" description="Limit on the requested roll and pitch (35 degrees)" causality="parameter" variability="fixed" initial="exact">
      <Real unit="rad" start="0.6108652381980153"/>
    </ScalarVariable>
    <!-- 34 -->
    <ScalarVariable name="x0" valueReference="33" description="Initial position, x" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m" start="0.0"/>
    </ScalarVariable>
    <!-- 35 -->
    <ScalarVariable name="y0" valueReference="34" description="Initial position, y" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m" start="0.0"/>
    </ScalarVariable>
    <!-- 36 -->
    <ScalarVariable name="z0" valueReference="35" description="Initial position, z" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m" start="0.0"/>
    </ScalarVariable>
    <!-- 37 -->
    <ScalarVariable name="vx0" valueReference="36" description="Initial velocity, x" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m/s" start="0.0"/>
    </ScalarVariable>
    <!-- 38 -->
    <ScalarVariable name="vy0" valueReference="37" description="Initial velocity, y" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m/s" start="0.0"/>
    </ScalarVariable>
    <!-- 39 -->
    <ScalarVariable name="vz0" valueReference="38" description="Initial velocity, z" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m/s" start="0.0"/>
    </ScalarVariable>
    <!-- 40 -->
    <ScalarVariable name="psi0" valueReference="39" description="Initial yaw angle" causality="parameter" variability="fixed" initial="exact">
      <Real unit="rad" start="0.0"/>
    </ScalarVariable>
    <!-- 41 -->
    <ScalarVariable name="substep" valueReference="40" description="RK4 sub-step inside doStep; a step of h takes round(h/substep) sub-steps" causality="parameter" variability="fixed" initial="exact">
      <Real unit="s" start="0.001"/>
    </ScalarVariable>
    <!-- 42 -->
    <ScalarVariable name="rotor_dynamics" valueReference="41" description="Actuator model: 0 ideal (thrust and torques act as the attitude controller requests them), 1 four rotors (mixer, first-order motors, speed limits)" causality="parameter" variability="fixed" initial="exact">
      <Real unit="1" start="0"/>
    </ScalarVariable>
    <!-- 43 -->
    <ScalarVariable name="motor_tau" valueReference="42" description="First-order time constant of each rotor's speed, with rotor_dynamics = 1 (0: the speed follows at once); default the slower of RotorS's two motor time constants (Furrer et al., RotorS, 2016: 0.0125 s up, 0.025 s down, the PX4 Gazebo multicopters' values)" causality="parameter" variability="fixed" initial="exact">
      <Real unit="s" start="0.025"/>
    </ScalarVariable>
    <!-- 44 -->
    <ScalarVariable name="thrust_coefficient" valueReference="43" description="Rotor thrust F = b w^2 (Corke, mdl_quadrotor)" causality="parameter" variability="fixed" initial="exact">
      <Real unit="N.s2/rad2" start="1.3234e-5"/>
    </ScalarVariable>
    <!-- 45 -->
    <ScalarVariable name="torque_coefficient" valueReference="44" description="Rotor reaction torque M = k w^2 (Corke, mdl_quadrotor)" causality="parameter" variability="fixed" initial="exact">
      <Real unit="N.m.s2/rad2" start="1.0697e-7"/>
    </ScalarVariable>
    <!-- 46 -->
    <ScalarVariable name="rotor_speed_min" valueReference="45" description="Lowest rotor speed, with rotor_dynamics = 1 (Corke, mdl_quadrotor: 5 rad/s)" causality="parameter" variability="fixed" initial="exact">
      <Real unit="rad/s" start="5.0"/>
    </ScalarVariable>
    <!-- 47 -->
    <ScalarVariable name="rotor_speed_max" valueReference="46" description="Highest rotor speed, with rotor_dynamics = 1 (Corke, mdl_quadrotor: 1000 rad/s, thrust-to-weight 1.35)" causality="parameter" variability="fixed" initial="exact">
      <Real unit="rad/s" start="1000.0"/>
    </ScalarVariable>
    <!-- 48 -->
    <ScalarVariable name="command_delay" valueReference="47" description="Transport delay of the command inputs, a ring buffer of one command per RK4 sub-step: round(command_delay / substep) sub-steps, at most 2000" causality="parameter" variability="fixed" initial="exact">
      <Real unit="s" start="0.0"/>
    </ScalarVariable>
    <!-- 49 -->
    <ScalarVariable name="command_lag" valueReference="48" description="First-order lag on the acceleration command after the delay (0: none)" causality="parameter" variability="fixed" initial="exact">
      <Real unit="s" start="0.0"/>
    </ScalarVariable>
    <!-- 50 -->
    <ScalarVariable name="wind_x" valueReference="49" description="Mean wind, x (world)" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m/s" start="0.0"/>
    </ScalarVariable>
    <!-- 51 -->
    <ScalarVariable name="wind_y" valueReference="50" description="Mean wind, y" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m/s" start="0.0"/>
    </ScalarVariable>
    <!-- 52 -->
    <ScalarVariable name="wind_z" valueReference="51" description="Mean wind, z (up)" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m/s" start="0.0"/>
    </ScalarVariable>
    <!-- 53 -->
    <ScalarVariable name="turb_sigma_x" valueReference="52" description="Turbulence intensity (standard deviation), x; MIL-F-8785C / MIL-HDBK-1797 Dryden longitudinal form on each axis" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m/s" start="0.0"/>
    </ScalarVariable>
    <!-- 54 -->
    <ScalarVariable name="turb_sigma_y" valueReference="53" description="Turbulence intensity, y" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m/s" start="0.0"/>
    </ScalarVariable>
    <!-- 55 -->
    <ScalarVariable name="turb_sigma_z" valueReference="54" description="Turbulence intensity, z" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m/s" start="0.0"/>
    </ScalarVariable>
    <!-- 56 -->
    <ScalarVariable name="turb_length_x" valueReference="55" description="Turbulence scale length, x (MIL-F-8785C low altitude L_u = h/(0.177 + 0.000823 h)^1.2 at its 10 ft floor)" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m" start="23.0"/>
    </ScalarVariable>
    <!-- 57 -->
    <ScalarVariable name="turb_length_y" valueReference="56" description="Turbulence scale length, y (L_v = L_u)" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m" start="23.0"/>
    </ScalarVariable>
    <!-- 58 -->
    <ScalarVariable name="turb_length_z" valueReference="57" description="Turbulence scale length, z (L_w = h at 10 ft)" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m" start="3.05"/>
    </ScalarVariable>
    <!-- 59 -->
    <ScalarVariable name="turb_speed" valueReference="58" description="Speed at which the frozen turbulence field passes the vehicle (Taylor), normally the mean wind speed: correlation time L/turb_speed" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m/s" start="3.0"/>
    </ScalarVariable>
    <!-- 60 -->
    <ScalarVariable name="wind_seed" valueReference="59" description="Seed of the turbulence (an integer in [0, 2^53]): the same seed gives the same wind" causality="parameter" variability="fixed" initial="exact">
      <Real unit="1" start="0.0"/>
    </ScalarVariable>
    <!-- 61 -->
    <ScalarVariable name="drag_coefficient" valueReference="60" description="Air drag F = c |w_air - v| (w_air - v) on the velocity of the air relative to the vehicle; 0 (no drag, no wind force) by default; 0.061 is 0.5 rho Cd A with rho = 1.225 kg/m3, Cd = 1, A = 0.1 m2 (our estimate for this frame)" causality="parameter" variability="fixed" initial="exact">
      <Real unit="kg/m" start="0.0"/>
    </ScalarVariable>
    <!-- 62 -->
    <ScalarVariable name="wind_vx" valueReference="61" description="Air velocity at the vehicle (mean wind plus turbulence), x" causality="output" variability="continuous" initial="calculated">
      <Real unit="m/s"/>
    </ScalarVariable>
    <!-- 63 -->
    <ScalarVariable name="wind_vy" valueReference="62" description="Air velocity at the vehicle, y" causality="output" variability="continuous" initial="calculated">
      <Real unit="m/s"/>
    </ScalarVariable>
    <!-- 64 -->
    <ScalarVariable name="wind_vz" valueReference="63" description="Air velocity at the vehicle, z" causality="output" variability="continuous" initial="calculated">
      <Real unit="m/s"/>
    </ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="5"/>
      <Unknown index="6"/>
      <Unknown index="7"/>
      <Unknown index="8"/>
      <Unknown index="9"/>
      <Unknown index="10"/>
      <Unknown index="11"/>
      <Unknown index="12"/>
      <Unknown index="13"/>
      <Unknown index="14"/>
      <Unknown index="15"/>
      <Unknown index="16"/>
      <Unknown index="17"/>
      <Unknown index="18"/>
      <Unknown index="19"/>
      <Unknown index="62"/>
      <Unknown index="63"/>
      <Unknown index="64"/>
    </Outputs>
    <InitialUnknowns>
      <Unknown index="5"/>
      <Unknown index="6"/>
      <Unknown index="7"/>
      <Unknown index="8"/>
      <Unknown index="9"/>
      <Unknown index="10"/>
      <Unknown index="11"/>
      <Unknown index="12"/>
      <Unknown index="13"/>
      <Unknown index="14"/>
      <Unknown index="15"/>
      <Unknown index="16"/>
      <Unknown index="17"/>
      <Unknown index="18"/>
      <Unknown index="19"/>
      <Unknown index="62"/>
      <Unknown index="63"/>
      <Unknown index="64"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
