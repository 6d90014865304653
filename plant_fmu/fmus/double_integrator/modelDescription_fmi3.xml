<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="double_integrator" instantiationToken="{9b2e6d1a-7f3c-4e8b-b1d4-2a6c8e0f5d02}"
  description="Double integrator r'' = u_a, integrated in closed form (FMI 3.0 co-simulation build of the same model.c)"
  generationTool="quadrotor-hybrid plant_fmu (hand-written C)" variableNamingConvention="flat">
  <CoSimulation modelIdentifier="double_integrator_fmi3" canHandleVariableCommunicationStepSize="true"
    canGetAndSetFMUState="true" canSerializeFMUState="true" providesDirectionalDerivatives="false"
    providesAdjointDerivatives="false" canReturnEarlyAfterIntermediateUpdate="false" hasEventMode="false"
    providesIntermediateUpdate="false" maxOutputDerivativeOrder="0"/>
  <UnitDefinitions>
    <Unit name="s"><BaseUnit s="1"/></Unit>
    <Unit name="m"><BaseUnit m="1"/></Unit>
    <Unit name="m/s"><BaseUnit m="1" s="-1"/></Unit>
    <Unit name="m/s2"><BaseUnit m="1" s="-2"/></Unit>
  </UnitDefinitions>
  <LogCategories>
    <Category name="logStatusError" description="Calls that failed, and why"/>
    <Category name="logAll" description="Everything"/>
  </LogCategories>
  <DefaultExperiment startTime="0" stopTime="10" stepSize="0.005"/>
  <ModelVariables>
    <Float64 name="time" valueReference="15" description="Simulation time" causality="independent" variability="continuous" unit="s"/>
    <Float64 name="ax_cmd" valueReference="0" description="Commanded acceleration, x" causality="input" variability="continuous" unit="m/s2" start="0"/>
    <Float64 name="ay_cmd" valueReference="1" description="Commanded acceleration, y" causality="input" variability="continuous" unit="m/s2" start="0"/>
    <Float64 name="az_cmd" valueReference="2" description="Commanded acceleration, z" causality="input" variability="continuous" unit="m/s2" start="0"/>
    <Float64 name="x" valueReference="3" description="Position, x" causality="output" variability="continuous" initial="calculated" unit="m"/>
    <Float64 name="y" valueReference="4" description="Position, y" causality="output" variability="continuous" initial="calculated" unit="m"/>
    <Float64 name="z" valueReference="5" description="Position, z" causality="output" variability="continuous" initial="calculated" unit="m"/>
    <Float64 name="vx" valueReference="6" description="Velocity, x" causality="output" variability="continuous" initial="calculated" unit="m/s"/>
    <Float64 name="vy" valueReference="7" description="Velocity, y" causality="output" variability="continuous" initial="calculated" unit="m/s"/>
    <Float64 name="vz" valueReference="8" description="Velocity, z" causality="output" variability="continuous" initial="calculated" unit="m/s"/>
    <Float64 name="x0" valueReference="9" description="Initial position, x" causality="parameter" variability="fixed" unit="m" start="0.0"/>
    <Float64 name="y0" valueReference="10" description="Initial position, y" causality="parameter" variability="fixed" unit="m" start="0.0"/>
    <Float64 name="z0" valueReference="11" description="Initial position, z" causality="parameter" variability="fixed" unit="m" start="0.0"/>
    <Float64 name="vx0" valueReference="12" description="Initial velocity, x" causality="parameter" variability="fixed" unit="m/s" start="0.0"/>
    <Float64 name="vy0" valueReference="13" description="Initial velocity, y" causality="parameter" variability="fixed" unit="m/s" start="0.0"/>
    <Float64 name="vz0" valueReference="14" description="Initial velocity, z" causality="parameter" variability="fixed" unit="m/s" start="0.0"/>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="3"/>
    <Output valueReference="4"/>
    <Output valueReference="5"/>
    <Output valueReference="6"/>
    <Output valueReference="7"/>
    <Output valueReference="8"/>
    <InitialUnknown valueReference="3"/>
    <InitialUnknown valueReference="4"/>
    <InitialUnknown valueReference="5"/>
    <InitialUnknown valueReference="6"/>
    <InitialUnknown valueReference="7"/>
    <InitialUnknown valueReference="8"/>
  </ModelStructure>
</fmiModelDescription>
